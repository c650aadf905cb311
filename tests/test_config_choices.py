"""The config's enumerated keys and the library's own tuples of the same names agree."""
import pytest

from flow2stereo_tf.config import Config, choices
from flow2stereo_tf.data.datasets import dataset_names
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.hardware import PRECISIONS
from flow2stereo_tf.losses.confidence import GEOMETRIC_MASKS
from flow2stereo_tf.losses.geometric import REDUCTIONS
from flow2stereo_tf.losses.photometric import CENSUS_KERNELS
from flow2stereo_tf.networks.pwc_net import RECOMPUTE
from flow2stereo_tf.ops.correlation import IMPLEMENTATIONS
from flow2stereo_tf.training.stage2.proxy_tasks import NOISE_TYPES

# (section, key, what the library accepts, the values only the config resolves)
LIBRARY = [
    ("model", "correlation", IMPLEMENTATIONS, {"auto"}),
    ("model", "recompute", RECOMPUTE, set()),
    ("train", "precision", PRECISIONS, {"auto"}),
    ("loss", "geometric_masks", GEOMETRIC_MASKS, set()),
    ("loss", "geometric_reduction", REDUCTIONS, set()),
    ("loss", "census_kernel", CENSUS_KERNELS, {"auto"}),
    ("self_supervision", "noise_type", NOISE_TYPES, set()),
]


@pytest.mark.parametrize("section,key,library,config_only", LIBRARY,
                         ids=[f"{s}.{k}" for s, k, _, _ in LIBRARY])
def test_library_names_are_the_configs(section, key, library, config_only):
    assert set(choices(section, key)) == set(library) | config_only
    assert len(set(library)) == len(library)


@pytest.mark.parametrize("section,key,library,config_only", LIBRARY,
                         ids=[f"{s}.{k}" for s, k, _, _ in LIBRARY])
def test_every_choice_is_accepted_and_another_refused(section, key, library, config_only):
    for value in choices(section, key):
        assert getattr(getattr(Config().override({f"{section}.{key}": value}), section), key) == value
    with pytest.raises(ConfigError, match=key):
        Config().override({f"{section}.{key}": "no_such_value"})


def test_a_key_that_is_not_enumerated_has_no_choices():
    with pytest.raises(KeyError):
        choices("train", "learning_rate")


def test_the_dataset_key_takes_the_registrys_trained_on_names(tmp_path):
    """``[data] dataset`` has no list in the config: the registry's trained-on entries are its
    values, and any other name is refused, naming them, when the samples are found."""
    from flow2stereo_tf.data.datasets import find_training_samples
    with pytest.raises(KeyError):
        choices("data", "dataset")
    assert set(dataset_names(training=True)) == {"synthetic", "kitti", "folders"}
    for name in ("no_such_dataset", "kitti2015"):  # unknown; known but only evaluated
        data = Config().override({"data.dataset": name, "data.root": str(tmp_path)}).data
        with pytest.raises(ConfigError, match="folders.*kitti.*synthetic|trained on: synthetic, kitti, folders"):
            find_training_samples(data)
