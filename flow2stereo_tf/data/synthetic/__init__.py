"""The synthetic stereo-video world: a procedural KITTI-like world with exact ground truth.

* :mod:`.scene` - its content: difficulty knobs (``WorldOptions``, ``world_options``), camera
  rig, trajectory, surfaces (``make_scene``);
* :mod:`.render` - ray casting, textures and exact correspondences (``render_view``,
  ``correspondence``);
* :mod:`.stats` - how hard a world is (per-frame statistics, merged, as text);
* :mod:`.dataset` - the world written in the KITTI 2015 layout (``render_world``) and read
  back (``read_world``), with each training sample's exact correspondences.

docs/synthetic.md describes the world and its layout.
"""
from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "scene": ("LAYOUTS", "NUM_FRAMES", "PRESETS", "REFERENCE_FRAME", "Scene", "WorldOptions",
              "make_scene", "world_options"),
    "render": ("Correspondence", "View", "correspondence", "correspondence_at",
               "correspondence_full", "pixel_grid", "render_view"),
    "stats": ("format_statistics", "frame_statistics", "merge_statistics"),
    "dataset": ("DEFAULT_SIZE", "PARTIAL_MARKER", "SAMPLE_FRAMES", "SAMPLE_VIEWS",
                "benchmark_ground_truth", "read_world", "render_world", "sample_correspondences",
                "sample_frames", "scene_rng"),
})
