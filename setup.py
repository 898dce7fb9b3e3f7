"""cpmpar: a parallel Consistent Particle Method solver for violent free-surface flows.

petsc4py, mpi4py and h5py (built with MPI) come from the system (Debian packages, cluster
modules or Spack); they are not listed in install_requires so that pip never tries to build
PETSc from source.  See README.md.
"""
from setuptools import find_packages, setup

setup(
    name="cpmpar",
    version="0.1.0",
    description="Parallel two-phase Consistent Particle Method (Luo, Koh & Bai) on PETSc and MPI",
    packages=find_packages(include=["cpmpar", "cpmpar.*"]),
    package_data={"cpmpar": ["cost_model.json"]},   # the cost forecast of `cpmpar check`
    python_requires=">=3.11",
    install_requires=["numpy>=1.22", "numba>=0.57,<0.61"],
    extras_require={"test": ["pytest>=7", "pytest-mpi>=0.6", "pytest-timeout>=2", "hypothesis>=6"]},
    entry_points={"console_scripts": ["cpmpar=cpmpar.cli:main"]},
)
