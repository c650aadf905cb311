"""Every relative link and every repository path that README.md and docs/*.md name exists, and
every repository path in the comments of configs/*.ini.

Checked: Markdown links and images ``[text](target)`` that are not URLs or anchors (resolved
against the document's folder), and the repository paths in inline code and code blocks: tokens
rooted at a top-level folder or file of the repository (``tools/x.py``, ``docs/y.md``,
``configs/z.ini``, ``flow2stereo_tf/...``, ``tests/...``, ``setup.py``), globs and ``{a,b}``
included, and ``python -m tools.x`` module spellings (-> ``tools/x.py``).

Not checked, on purpose: what a command writes or a user provides (``runs/...``, ``OUT/...``,
``/data/kitti2015``, ``my_videos/...``: not rooted in the repository) and placeholders inside a
repository path (a segment in capitals such as ``configs/X.ini``, or ``<...>``).
"""
import glob
import itertools
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ["README.md"] + sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "docs", "*.md")))
CONFIGS = sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "configs", "*.ini")))
TOP_FOLDERS = ("flow2stereo_tf", "tools", "docs", "configs", "tests")
TOP_FILES = ("README.md", "setup.py", "pytest.ini", "ruff.toml")

_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)
_INLINE = re.compile(r"`([^`\n]+)`")
_MODULE = re.compile(r"python3? -m ((?:tools|flow2stereo_tf)(?:\.\w+)+)")
_PATH = re.compile(rf"^(?:\./)?((?:{'|'.join(TOP_FOLDERS)})(?:/[\w.*{{}},<>-]*)*|{'|'.join(map(re.escape, TOP_FILES))})$")
_TRAILING = ",;:.)]'\""


def link_targets(text: str):
    """The relative targets of the Markdown links and images in ``text``, outside code (anchors
    dropped)."""
    for target in _LINK.findall(_INLINE.sub("", _FENCE.sub("", text))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL (http:, mailto:, ...) or an anchor in the same page
        yield target.split("#", 1)[0]


def code_spans(text: str):
    """The text of every code block and inline code span of ``text``."""
    yield from (m.group(0) for m in _FENCE.finditer(text))
    yield from _INLINE.findall(_FENCE.sub("", text))


def _is_placeholder(path: str) -> bool:
    segments = [os.path.splitext(s)[0] for s in path.split("/")]
    return "<" in path or any(s and re.fullmatch(r"[A-Z][A-Z0-9_]*", s) for s in segments)


def repo_paths(span: str):
    """The repository paths a code span names (placeholders left out)."""
    for module in _MODULE.findall(span):
        yield module.replace(".", "/") + ".py"
    for token in re.split(r"[\s=]+", span):
        token = token.strip(_TRAILING)
        m = _PATH.match(token)
        if m and not _is_placeholder(m.group(1)):
            yield m.group(1)


def _expand_braces(path: str):
    """``a_{1,2}.json`` -> ``a_1.json``, ``a_2.json`` (shell brace expansion, no nesting)."""
    parts = re.split(r"\{([^{}]*)\}", path)
    options = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return ["".join(c) for c in itertools.product(*options)]


def exists_in_repo(path: str, base: str = ROOT) -> bool:
    """A file or folder (a glob: at least one match) under ``base``."""
    return all(glob.glob(os.path.join(base, p)) or os.path.exists(os.path.join(base, p))
               for p in _expand_braces(path.rstrip("/") or "."))


def missing_in(doc: str, text: str) -> list:
    """"doc: what" for every link target and repository path of ``text`` that does not exist."""
    folder = os.path.join(ROOT, os.path.dirname(doc))
    out = [f"{doc}: link {t}" for t in link_targets(text) if not exists_in_repo(t, folder)]
    for span in code_spans(text):
        out += [f"{doc}: path {p}" for p in repo_paths(span) if not exists_in_repo(p)]
    return sorted(set(out))


@pytest.mark.parametrize("doc", DOCS)
def test_every_link_and_path_exists(doc):
    with open(os.path.join(ROOT, doc), encoding="utf-8") as f:
        assert missing_in(doc, f.read()) == []


@pytest.mark.parametrize("config", CONFIGS)
def test_every_path_in_a_config_comment_exists(config):
    with open(os.path.join(ROOT, config), encoding="utf-8") as f:
        comments = [line.split("#", 1)[1] for line in f if "#" in line]
    assert [p for line in comments for p in repo_paths(line) if not exists_in_repo(p)] == []


def test_the_checker_finds_what_is_missing():
    text = ("See [the notebook](notebook.md), [gone](gone.md#part), [web](https://x.org/a.md), "
            "[here](#top) and ![figure](images/demo.png).\n"
            "Run `python tools/train_synthetic_short.py` or `python -m tools.not_a_tool --out runs/x`;\n"
            "`configs/stage1_*.ini`, `configs/stage9_*.ini`, `configs/X.ini`, `OUT/images/demo.png`,\n"
            "`docs/runs/bench_<cpu>.json`, `docs/runs/bench_idle_stage1_grey_fused_{1,2}.json`,\n"
            "`docs/runs/bench_idle_stage1_grey_fused_{1,3}.json`.\n"
            "```bash\nflow2stereo train --config=configs/missing.ini --out runs/mine\n"
            "python -c 'f = s[\"flow\"](image1=a)'\n```\n")
    assert missing_in("docs/page.md", text) == [
        "docs/page.md: link gone.md",
        "docs/page.md: path configs/missing.ini",
        "docs/page.md: path configs/stage9_*.ini",
        "docs/page.md: path docs/runs/bench_idle_stage1_grey_fused_{1,3}.json",
        "docs/page.md: path tools/not_a_tool.py",
        "docs/page.md: path tools/train_synthetic_short.py",
    ]
