"""`pip install .` builds the C firmware's extension and the plant's (setup.py), and without a C compiler the install still succeeds.

Each test copies the source tree to a temporary directory, installs it with pip (no dependencies: those come from the
interpreter running the tests) into a new venv, and runs the installed `nxtway` from outside the checkout, with
PYTHONPATH unset and NXTWAY_C_CACHE pointing at an empty directory:
- with the C compiler: the package holds the compiled extensions (the C firmware, the plant's RK4, the sweep's vector
  kernels), `nxtway sil --firmware c` runs them (its loop in the kernels) and compiles nothing (the cache stays empty);
  once a shipped C source is changed, the installed extension is refused (its source hash differs) and the firmware is
  compiled on first use instead;
- editable (`pip install -e`), with the compiler: the module is built into the source tree and used from there;
- with CC=/bin/false: the install succeeds with a warning, the package ships the reason instead of the extension, and
  `nxtway sil --firmware c` exits 2 saying, in one line, that the C firmware was not built and why; `nxtway sil` runs
  the Python firmware, the plant saying in one line that it runs its Python loop.
The venv is made without pip and sees the test interpreter's site-packages, less any nxtway installed there, through a
.pth file (its own site-packages come first), so the installed nxtway is the one imported; pip is the test interpreter's. The build runs without build
isolation where setuptools can build a wheel here (setuptools >= 70.1, or the wheel package), else pip sets up the
isolated build environment from the index (setuptools and cffi).
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from logs.reader import LogReader

pytestmark = pytest.mark.install

pytest.importorskip("cffi", reason="the C firmware needs cffi")

ROOT = Path(__file__).resolve().parent.parent
SKIP = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "runs", "__pycache__", ".pytest_cache", ".hypothesis",
                              "node_modules", "*.mcap", "*.so", "_nxf_not_built.txt")


def _no_isolation_possible() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    version = tuple(int(x) for x in setuptools.__version__.split(".")[:2] if x.isdigit())
    if version >= (70, 1):
        return True
    try:
        import wheel  # noqa: F401  # bdist_wheel of older setuptools
    except ImportError:
        return False
    return version >= (61, 0)


def _dependencies_only(site_dirs: list[str], into: Path) -> Path:
    """A directory of links to what the test interpreter's site-packages hold, minus nxtway itself.

    An nxtway installed there (CI installs it before the tests) would shadow an editable install in the venv: setuptools'
    editable finder comes after sys.path's entries.
    """
    ours = {"nxtway", "firmware_py", "firmware_c", "plant", "hil", "logs", "sweep", "hil_testing", "bench", "tests"}
    into.mkdir()
    for site_dir in site_dirs:
        for entry in Path(site_dir).iterdir():
            name = entry.name
            if name in ours or name.startswith(("nxtway-", "nxtway.", "__editable__")) or (into / name).exists():
                continue
            (into / name).symlink_to(entry)
    return into


def _install(tmp: Path, extra_env: dict[str, str], editable: bool = False) -> tuple[Path, Path, subprocess.CompletedProcess, dict[str, str]]:
    """(venv, its site-packages, pip's result, the environment to run it with): the source tree (tmp/src) installed into a
    new venv (editable: `pip install -e`)."""
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    purelib = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('platlib'))"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    ours = [p for p in [*site.getsitepackages(), site.getusersitepackages(), sysconfig.get_path("platlib"), sysconfig.get_path("purelib")]
            if Path(p).is_dir()]
    (purelib / "zz_test_interpreter.pth").write_text(str(_dependencies_only(list(dict.fromkeys(ours)), tmp / "deps")) + "\n")
    cache = tmp / "c_cache"
    cache.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PIP_REQUIRE_VIRTUALENV")}
    env.update(NXTWAY_C_CACHE=str(cache), **extra_env)
    args = [str(python), "-m", "pip", "install", "-v", "--no-deps", "--ignore-installed", "--disable-pip-version-check"]
    if _no_isolation_possible():
        args.append("--no-build-isolation")
    pip = subprocess.run([*args, *(["-e"] if editable else []), str(src)], capture_output=True, text=True, timeout=900, env=env, cwd=tmp)
    assert pip.returncode == 0, pip.stdout[-4000:] + pip.stderr[-4000:]
    where = subprocess.run([str(python), "-c", "import firmware_c, nxtway; print(firmware_c.__file__); print(nxtway.__file__)"],
                           capture_output=True, text=True, env=env, cwd=tmp, check=True).stdout.split()
    assert all(Path(p).is_relative_to(src if editable else purelib) for p in where), where  # the installed package, not the checkout
    return venv, purelib, pip, env


def _files(directory: Path) -> list[Path]:
    return sorted(p for p in directory.rglob("*"))


def _extensions(directory: Path) -> list[Path]:
    """The compiled extensions under `directory`."""
    return sorted(directory.rglob("*" + sysconfig.get_config_var("EXT_SUFFIX")))


def test_pip_install_builds_the_c_firmware_and_the_installed_package_compiles_nothing_at_run_time(tmp_path) -> None:
    if not shutil.which(os.environ.get("CC", "cc")) and not shutil.which("gcc"):
        pytest.skip("no C compiler")
    venv, purelib, _, env = _install(tmp_path, {})
    cache = Path(env["NXTWAY_C_CACHE"])
    ext = purelib / "firmware_c" / ("_nxf_cffi" + sysconfig.get_config_var("EXT_SUFFIX"))
    assert ext.is_file() and not (purelib / "firmware_c" / "_nxf_not_built.txt").exists()
    assert (purelib / "plant" / ("_nxplant_cffi" + sysconfig.get_config_var("EXT_SUFFIX"))).is_file()  # the plant's RK4 in C
    assert (purelib / "sim" / "batch" / ("_nxvk_cffi" + sysconfig.get_config_var("EXT_SUFFIX"))).is_file()  # the batch engine's kernels

    log = tmp_path / "sil_c.mcap"
    run = subprocess.run([str(venv / "bin" / "nxtway"), "sil", "--firmware", "c", "--duration", "2", "--out", str(log)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode in (0, 1) and run.stderr == "", run.stderr  # a 2 s demo fails its criteria: exit 1
    with LogReader(log) as r:
        meta = r.metadata()
    assert meta["nxtway.run"]["firmware_implementation"] == "c"
    assert meta["nxtway.sil_loop"] == {"loop": "vector kernels"}  # the closed loop in the installed kernels
    assert _extensions(cache) == []  # nothing compiled at run time (the kernels' load checks leave only a marker)
    which = subprocess.run([str(venv / "bin" / "python"), "-m", "firmware_c.build"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=300)
    assert which.returncode == 0 and which.stdout.strip() == f"installed {ext}", which.stdout + which.stderr
    assert _extensions(cache) == []

    # a shipped source changed after the install: the installed extension is refused, the firmware compiled on first use
    source = purelib / "firmware_c" / "src" / "nxf_firmware.c"
    source.write_text(source.read_text() + "/* changed after the install */\n")
    which = subprocess.run([str(venv / "bin" / "python"), "-m", "firmware_c.build"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=300)
    assert which.returncode == 0, which.stderr
    assert which.stdout.startswith(f"cache {cache}/") and f"the extension built at install ({ext}) is of other sources" in which.stdout, \
        which.stdout
    assert [p.name for p in _extensions(cache)] == [ext.name]


def test_an_editable_install_builds_the_c_firmware_into_the_source_tree(tmp_path) -> None:
    """`pip install -e .` (setuptools builds the module aside and copies it into the source tree): used from there."""
    if not shutil.which(os.environ.get("CC", "cc")) and not shutil.which("gcc"):
        pytest.skip("no C compiler")
    venv, _, _, env = _install(tmp_path, {}, editable=True)
    ext = tmp_path / "src" / "firmware_c" / ("_nxf_cffi" + sysconfig.get_config_var("EXT_SUFFIX"))
    assert ext.is_file() and not (ext.parent / "_nxf_not_built.txt").exists()
    which = subprocess.run([str(venv / "bin" / "python"), "-m", "firmware_c.build"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=300)
    assert which.returncode == 0 and which.stdout.strip() == f"installed {ext}", which.stdout + which.stderr
    assert _files(Path(env["NXTWAY_C_CACHE"])) == []


def test_without_a_c_compiler_pip_install_succeeds_and_the_c_firmware_says_it_was_not_built(tmp_path) -> None:
    venv, purelib, pip, env = _install(tmp_path, {"CC": "/bin/false"})
    assert "WARNING: the C firmware (firmware_c._nxf_cffi) was not built" in pip.stdout + pip.stderr
    assert not list((purelib / "firmware_c").glob("_nxf_cffi*"))
    assert "WARNING: sim.batch._nxvk_cffi (the sweep's vector kernels) was not built" in pip.stdout + pip.stderr
    note = (purelib / "firmware_c" / "_nxf_not_built.txt").read_text()
    assert "/bin/false" in note, note

    log = tmp_path / "sil_c.mcap"
    run = subprocess.run([str(venv / "bin" / "nxtway"), "sil", "--firmware", "c", "--duration", "2", "--out", str(log)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    said = run.stderr.strip()  # the error alone: the C firmware is sought before the plant is made
    assert "\n" not in said, said
    assert said.startswith("nxtway sil: error: the C firmware was not built: the build at install failed: ") and "/bin/false" in said, said
    assert "on first use: compiling nxf_firmware.c failed" in said, said
    assert not log.exists()
    # the Python firmware is unaffected, and the plant runs its Python loop, saying so once
    run = subprocess.run([str(venv / "bin" / "nxtway"), "sil", "--duration", "2", "--out", str(log)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    plant_said = run.stderr.rstrip("\n")
    assert plant_said.startswith("nxtway: plant: C plant unavailable, using Python (compiling nx_body.c failed"), plant_said
    assert run.returncode in (0, 1) and "\n" not in plant_said, run.stderr
