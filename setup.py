"""Install with ``pip install -e .[cpu,test]`` (CPU) or ``pip install -e .[gpu,test]`` (GPU).

TensorFlow is not in ``install_requires`` on purpose: the CPU wheel
(``tensorflow-cpu``) and the GPU wheel (``tensorflow``) provide the same
package, and forcing one would break users of the other.  Pick the extra.
"""
import re

from setuptools import find_packages, setup

# One home for the version: the package's __version__ (what `flow2stereo --version` prints).
VERSION = re.search(r'^__version__ = "([^"]+)"', open("flow2stereo_tf/__init__.py", encoding="utf-8").read(),
                    re.M).group(1)
ONNX = ["tf2onnx>=1.17", "onnxruntime>=1.17"]

setup(
    name="flow2stereo-tf",
    version=VERSION,
    description="Flow2Stereo (CVPR 2020): self-supervised optical flow and stereo in TensorFlow 2",
    long_description=open("README.md", encoding="utf-8").read(),
    long_description_content_type="text/markdown",
    packages=find_packages(include=["flow2stereo_tf", "flow2stereo_tf.*"]),
    python_requires=">=3.10",
    install_requires=[
        # TensorFlow 2.21 needs keras>=3.12; tested with 3.16 (what it installs).
        # training/optimizer.py's FusedAdam reads private attributes of Keras's Adam and falls
        # back to Keras's update, with a warning, where a Keras lacks them.
        "keras>=3.12,<3.17",
        "numpy>=1.24",
        "opencv-python-headless>=4.8",
        "tqdm>=4.60",
    ],
    extras_require={
        "cpu": ["tensorflow-cpu>=2.21,<2.22"],
        # TensorFlow's own GPU extra: the CUDA and cuDNN libraries come as pip wheels.
        "gpu": ["tensorflow[and-cuda]>=2.21,<2.22"],
        "onnx": ONNX,
        # The test extra includes the ONNX extra so that a fresh clone runs every test.
        "test": ["pytest>=7", "pypng>=0.20220715", "scikit-image>=0.22"] + ONNX,
    },
    entry_points={"console_scripts": ["flow2stereo=flow2stereo_tf.cli:main"]},
    license="MIT",
)
