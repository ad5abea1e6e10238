"""Build step beside pyproject.toml: a wheel carries the repository's experiment and protocol
files (``eval/``, ``protocols/``, their source) as ``shbmm/shipped/`` so that ``pip install
shbmm`` can ``shbmm run quick`` (:mod:`shbmm.experiment.shipped`)."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent


class BuildPy(build_py):
    """``build_py``, then the shipped folders copied into the built package."""

    def run(self):
        super().run()
        if self.editable_mode:  # an editable install reads the checkout's own folders
            return
        for name in ("eval", "protocols"):
            shutil.copytree(
                ROOT / name,
                Path(self.build_lib) / "shbmm" / "shipped" / name,
                dirs_exist_ok=True,
                ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
            )


setup(cmdclass={"build_py": BuildPy})
