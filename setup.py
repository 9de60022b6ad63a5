"""The one compiled module, spjctl._native (the simulator's truth in C, spjctl/native.py).

Everything else is in pyproject.toml. The extension is optional: without a C compiler the
install goes on and the simulator runs its Python path, which gives the same numbers.
``spjctl bench --against REV`` builds a revision's module with :func:`native_extension`.
"""

from setuptools import Extension, setup


def native_extension() -> Extension:
    import numpy

    return Extension(
        "spjctl._native",
        ["spjctl/_native.c"],
        include_dirs=[numpy.get_include()],
        # Bit-identical to the Python path: no fused multiply-adds but the explicit fma() calls,
        # no fast-math, libm's own sin and cos (no sincos merging).
        extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin", "-std=c11"],
        optional=True,
    )


if __name__ == "__main__":  # (setuptools' build backend runs this file as __main__ too)
    setup(ext_modules=[native_extension()])
