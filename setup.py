"""The compiled parts: the plant's state derivative (sim_ecu/_plant_deriv.c), the checked frame
encoder (hil/protocol/_fastframe.c), the estimator's tyre forces (controller/_ekf_forces.c) and
the controller's scalar and element-wise kernels (controller/_kernels.c), the closed loop's
largest single costs in Python. Optional: where they cannot be built (no C compiler), the
install goes on and the plant, the codec, the estimator and the controller run their Python
functions, which give the same results bit for bit (docs/performance.md). Everything else is in
pyproject.toml."""

import hashlib
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# Each source's hash goes into its module: a tree whose source has changed since its build (an
# editable install after a pull) is told, and falls back to Python (sim_ecu/vehicle.py,
# hil/protocol/fastcodec.py).
def _sha256(source: str) -> str:
    return hashlib.sha256((Path(__file__).parent / source).read_bytes()).hexdigest()


def _extension(name: str, source: str, macro: str) -> Extension:
    return Extension(name, [source], optional=True, define_macros=[(macro, f'"{_sha256(source)}"')])


class BuildExt(build_ext):
    """No fused multiply-adds: the compiled code must round as CPython's float operations
    do (GCC contracts a * b + c by default where the CPU has FMA, e.g. on arm64)."""

    def build_extensions(self):
        if self.compiler.compiler_type == "unix":
            for ext in self.extensions:
                ext.extra_compile_args = [*ext.extra_compile_args, "-ffp-contract=off", "-fno-fast-math"]
        super().build_extensions()


setup(
    ext_modules=[_extension("sim_ecu._plant_deriv", "sim_ecu/_plant_deriv.c", "PLANT_DERIV_SOURCE_SHA256"),
                 _extension("hil.protocol._fastframe", "hil/protocol/_fastframe.c", "FASTFRAME_SOURCE_SHA256"),
                 _extension("controller._ekf_forces", "controller/_ekf_forces.c", "EKF_FORCES_SOURCE_SHA256"),
                 _extension("controller._kernels", "controller/_kernels.c", "KERNELS_SOURCE_SHA256")],
    cmdclass={"build_ext": BuildExt},
)
