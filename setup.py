"""The one compiled part: the plant's state derivative (sim_ecu/_plant_deriv.c), the closed loop's
largest single cost in Python. Optional: where it cannot be built (no C compiler), the install
goes on and the plant runs its Python derivative, which gives the same results bit for bit
(docs/performance.md). Everything else is in pyproject.toml."""

import hashlib
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCE = "sim_ecu/_plant_deriv.c"
# The source's hash goes into the module: a tree whose source has changed since its build (an
# editable install after a pull) is told, and the plant falls back to Python (sim_ecu/vehicle.py).
SOURCE_SHA256 = hashlib.sha256((Path(__file__).parent / SOURCE).read_bytes()).hexdigest()


class BuildExt(build_ext):
    """No fused multiply-adds: the compiled derivative must round as CPython's float operations
    do (GCC contracts a * b + c by default where the CPU has FMA, e.g. on arm64)."""

    def build_extensions(self):
        if self.compiler.compiler_type == "unix":
            for ext in self.extensions:
                ext.extra_compile_args = [*ext.extra_compile_args, "-ffp-contract=off", "-fno-fast-math"]
        super().build_extensions()


setup(
    ext_modules=[Extension("sim_ecu._plant_deriv", [SOURCE], optional=True,
                           define_macros=[("PLANT_DERIV_SOURCE_SHA256", f'"{SOURCE_SHA256}"')])],
    cmdclass={"build_ext": BuildExt},
)
