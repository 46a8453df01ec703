"""Point the ROS 2 wheels' exported CMake targets at this venv's Python and numpy headers.

The PyPI wheels of ROS 2 Jazzy were built in a manylinux container, and their exported
``*Export.cmake`` files name that machine's ``/opt/python/cp311-cp311`` include paths; CMake's
configure of any interface package fails until those paths exist. Rewriting them in place is
idempotent and touches nothing outside the venv.
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILD_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main() -> int:
    share = Path(sys.prefix) / "share"
    replacements = {
        BUILD_NUMPY_INCLUDE: numpy.get_include(),
        BUILD_PYTHON_INCLUDE: sysconfig.get_paths()["include"],
    }
    fixed = 0
    for cmake_file in share.glob("*/cmake/*.cmake"):
        text = cmake_file.read_text()
        if not any(old in text for old in replacements):
            continue
        for old, new in replacements.items():
            text = text.replace(old, new)
        cmake_file.write_text(text)
        fixed += 1
    print(f"fix_wheel_cmake: rewrote {fixed} CMake file(s) under {share}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
