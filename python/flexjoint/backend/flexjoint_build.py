"""The build backend of the flexjoint wheel: maturin, after packaging the FMUs into the package.

Why a wrapper: the FMUs in the wheel must carry the project's own shared library
(target/release/libflexjoint.so, the root crate's cdylib), which exports the FMI 2.0 and 3.0
functions and links nothing of Python; the extension module that maturin builds is another
binary (it needs a Python interpreter around it), so it cannot stand in for it. maturin has no
pre-build hook, so this backend runs the project's own packaging command first,

    cargo run --release -p flexjoint -- --fmu-dir python/flexjoint/flexjoint/fmu fmu

which builds the cdylib (in the workspace's shared target/, next to the extension's build) and
writes the FMI 2.0 FMUs, the FMI 3.0 ones (fmu/fmi3/) and the SSP into the package folder, and
then hands over to maturin, whose `include` puts that folder into the wheel. The FMUs are thus
rebuilt from the same sources as the extension on every wheel build, never stale.

Everything else (requirements, metadata, sdist) is maturin's own.
"""

import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig

import maturin
from maturin import (  # noqa: F401  (re-exported: the PEP 517 hooks left to maturin)
    get_requires_for_build_editable,
    get_requires_for_build_sdist,
    get_requires_for_build_wheel,
    prepare_metadata_for_build_editable,
    prepare_metadata_for_build_wheel,
    build_sdist,
)

# maturin's hooks run the `maturin` program from PATH. pip puts the build environment's scripts
# there only for an isolated build; with --no-build-isolation (scripts/test.sh) maturin is in the
# scripts folder of the interpreter running this backend, which need not be on PATH.
_scripts = sysconfig.get_path("scripts")
if _scripts and _scripts not in os.environ.get("PATH", "").split(os.pathsep):
    os.environ["PATH"] = _scripts + os.pathsep + os.environ.get("PATH", "")

PACKAGE = pathlib.Path(__file__).resolve().parents[1]  # python/flexjoint
ROOT = PACKAGE.parents[1]  # the repository
FMU_DIR = PACKAGE / "flexjoint" / "fmu"


def _package_fmus():
    manifest = ROOT / "Cargo.toml"
    if not manifest.is_file():
        raise RuntimeError(
            f"flexjoint: no {manifest}: build the wheel from a clone of the repository "
            "(pip install python/flexjoint), where the FMUs' library is built"
        )
    cargo = shutil.which("cargo")
    if cargo is None:
        raise RuntimeError("flexjoint: cargo is not on PATH: install Rust (rustup) to build the package")
    command = [
        cargo, "run", "--release", "--quiet", "--manifest-path", str(manifest),
        "-p", "flexjoint", "--bin", "flexjoint", "--",
        "--fmu-dir", str(FMU_DIR), "fmu",
    ]
    print("flexjoint: packaging the FMUs into the wheel:", " ".join(command), file=sys.stderr, flush=True)
    # The FMU list goes to stderr, which pip shows with -v; stdout is the backend's.
    subprocess.run(command, check=True, cwd=ROOT, stdout=sys.stderr)


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    _package_fmus()
    return maturin.build_wheel(wheel_directory, config_settings, metadata_directory)


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    # An editable install imports from this folder, FMUs included.
    _package_fmus()
    return maturin.build_editable(wheel_directory, config_settings, metadata_directory)
