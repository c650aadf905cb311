#!/usr/bin/env python3
"""Copy the subset of the TF1 golden files that the tests read into tests/data/tf1_golden/.

Usage (from anywhere):
    python -m tools.dev.refresh_test_goldens [SOURCE_GOLDEN_DIR]

SOURCE_GOLDEN_DIR is a full golden folder as written by the TF1 runner
(default: ../shared/reference/tf1_golden next to the repository).  The script
replaces the data files in tests/data/tf1_golden/ (MANIFEST.md, which is ours,
is kept), writes FILES.sha256 (`sha256sum -c FILES.sha256` inside that folder
checks the copy) and prints the sizes.  Standard library only.
"""
import argparse
import fnmatch
import gzip
import hashlib
import os
import shutil
import sys

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tools/dev/ -> the root
DEST = os.path.join(REPO, "tests", "data", "tf1_golden")
DEFAULT_SOURCE = os.path.join(REPO, "..", "shared", "reference", "tf1_golden")

# What tests/*.py read (found by tracing the golden-reading test files); paths
# relative to the golden folder, fnmatch patterns ('*' also matches '/').
NEEDED = [
    "scalars.json",                      # test_losses, test_evaluate
    "numerical_spread.json",             # golden_spread fixture (conftest)
    "ddflow_ckpt/model.index",           # tf1_model fixture, test_tf1_parity
    "ddflow_ckpt/model.data-00000-of-00001",
    "ddflow_100x200/*.npy",              # top level only, see EXCLUDED
    "ddflow_128x256/*.npy",
    "ddflow_128x256/intermediate/estimator_level_[246]_input_fw.npy",
    "ddflow_teacher/*",                  # test_data_io, test_pipeline
    "ddflow_test/flow_est_color_ddflow_*.npy",  # test_visualize
    "warp_cases/*.npy",                  # test_ops
    "resize_cases/*.npy",                # test_ops, test_pipeline
    "cost_volume_cases/*.npy",           # test_ops
    "occlusion_cases/*.npy",             # test_census_occlusion
]
EXCLUDED = ["warp_cases/*_s[xy].npy"]  # border_positions sample coordinates: not read
SOURCE_MANIFEST = ("MANIFEST.md", "SOURCE_MANIFEST.md")  # the full set's own documentation
OURS = {"MANIFEST.md"}  # hand-written, never touched here


def _wanted(rel):
    if any(fnmatch.fnmatchcase(rel, p) for p in EXCLUDED):
        return False
    for p in NEEDED:
        # a pattern without '/' after its folder must not reach into sub-folders
        if fnmatch.fnmatchcase(rel, p) and rel.count("/") == p.count("/"):
            return True
    return False


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def main(argv):
    p = argparse.ArgumentParser(description="Copy the TF1 golden files the tests read into tests/data/tf1_golden/.")
    p.add_argument("source", nargs="?", default=DEFAULT_SOURCE, metavar="SOURCE_GOLDEN_DIR",
                   help="a full golden folder as the TF1 runner writes it (default: %(default)s)")
    source = os.path.abspath(p.parse_args(argv[1:]).source)
    if not os.path.isfile(os.path.join(source, "MANIFEST.md")):
        sys.exit(f"not a TF1 golden folder (no MANIFEST.md): {source}")
    files = []
    for root, _, names in os.walk(source):
        for n in names:
            rel = os.path.relpath(os.path.join(root, n), source).replace(os.sep, "/")
            if _wanted(rel):
                files.append(rel)
    files.sort()
    unmatched = [p for p in NEEDED if not any(fnmatch.fnmatchcase(f, p) for f in files)]
    if unmatched:
        sys.exit(f"{source} lacks files the tests need: {unmatched}")

    os.makedirs(DEST, exist_ok=True)
    for entry in os.listdir(DEST):  # drop the old copy (not our MANIFEST.md)
        path = os.path.join(DEST, entry)
        if entry in OURS:
            continue
        if os.path.isdir(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
    raw = gz = 0
    sums = []
    for rel in files + [SOURCE_MANIFEST]:
        src_rel, dst_rel = rel if isinstance(rel, tuple) else (rel, rel)
        dst = os.path.join(DEST, dst_rel)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        shutil.copyfile(os.path.join(source, src_rel), dst)  # no mode bits: the shared set is read-only
        with open(dst, "rb") as f:
            data = f.read()
        raw += len(data)
        gz += len(gzip.compress(data, 6))
        sums.append(f"{_sha256(dst)}  {dst_rel}")
    with open(os.path.join(DEST, "FILES.sha256"), "w", encoding="utf-8") as f:
        f.write("\n".join(sums) + "\n")
    print(f"copied {len(files)} golden files + SOURCE_MANIFEST.md from {source}")
    print(f"into {DEST}")
    print(f"raw {raw / 1e6:.2f} MB, gzip -6 per file {gz / 1e6:.2f} MB (about what git packs)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
