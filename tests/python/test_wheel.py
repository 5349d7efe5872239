"""The add-on's wheel runs on a user's machine: `auditwheel show` finds no library outside the
manylinux allow-list, the module is compiled for the x86-64-v3 baseline (no AVX-512), and the module
bundled in both add-on packages imports and fits the example in a mount namespace where every
library it would otherwise take from Debian (Ceres, glog, gflags, SuiteSparse, BLAS/LAPACK,
gfortran, gomp) is hidden. The unrepaired wheel (build/addon/raw/) is the negative control: it must
fail there. Needs build/addon (scripts/build_addon.sh); the namespace needs root and unshare."""
from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile

import pytest

from grammar import _cpu

ROOT = pathlib.Path(__file__).resolve().parents[2]
ADDON = pathlib.Path(os.environ.get("GRAMMAR_ADDON_DIR", ROOT / "build" / "addon"))
MANIFEST = ROOT / "addon" / "grammar_blender" / "blender_manifest.toml"
VERSION = "0.1.0"
# What a manylinux wheel may take from the system (glibc, libstdc++, libgcc_s): never hidden.
SYSTEM = {"linux-vdso.so.1", "ld-linux-x86-64.so.2", "libc.so.6", "libm.so.6", "libpthread.so.0",
          "libdl.so.2", "librt.so.1", "libstdc++.so.6", "libgcc_s.so.1"}


def _manifest_wheel() -> str:
    return re.search(r'^wheels = \["\./wheels/(.+)"\]', MANIFEST.read_text(), re.M).group(1)


def _built(path: pathlib.Path) -> pathlib.Path:
    assert path.exists(), f"{path} is missing: run scripts/build_addon.sh first"
    return path


@pytest.fixture(scope="module")
def wheel() -> pathlib.Path:
    return _built(ADDON / "wheels" / _manifest_wheel())


@pytest.fixture(scope="module")
def raw_wheel() -> pathlib.Path:
    found = sorted(_built(ADDON / "raw").glob("*.whl"))
    assert len(found) == 1, found
    return found[0]


def _auditwheel_show(path: pathlib.Path) -> dict:
    run = subprocess.run([sys.executable, "-m", "auditwheel", "show", "--json", str(path)],
                         capture_output=True, text=True, check=True)
    return json.loads(run.stdout)


def test_auditwheel_finds_no_external_library(wheel, raw_wheel):
    shown = _auditwheel_show(wheel)
    plat = wheel.name.rsplit("-", 1)[1].removesuffix(".whl")
    assert shown["overall_tag"] == plat and not shown["unsupported_isa"], shown
    assert shown["external_libs"] == {}, shown["external_libs"]
    # Control: auditwheel does list what the wheel before the repair takes from Debian.
    raw = _auditwheel_show(raw_wheel)
    assert {"libglog.so.1", "libcholmod.so.3", "libgomp.so.1"} <= raw["external_libs"].keys(), raw


def _unpack(zip_path: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    with zipfile.ZipFile(zip_path) as z:
        z.extractall(dest)
    return dest


@pytest.fixture(scope="module")
def sites(tmp_path_factory, wheel, raw_wheel) -> dict[str, pathlib.Path]:
    """Folders that hold an importable `grammar`: the legacy zip's vendor/, the extension zip's
    wheel unpacked as Blender installs it, and the unrepaired wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    legacy = _unpack(_built(ADDON / f"grammar_blender-{VERSION}-legacy.zip"), tmp / "legacy")
    ext = _unpack(_built(ADDON / f"grammar_blender-{VERSION}.zip"), tmp / "ext")
    return {"legacy": legacy / "grammar_blender" / "vendor",
            "extension": _unpack(ext / "wheels" / wheel.name, tmp / "ext_site"),
            "raw": _unpack(raw_wheel, tmp / "raw_site")}


def _module(site: pathlib.Path) -> pathlib.Path:
    found = list((site / "grammar").glob("_native*.so"))
    assert len(found) == 1, found
    return found[0]


def _ldd(path: pathlib.Path, wrap: list[str] | None = None) -> dict[str, str]:
    run = subprocess.run([*(wrap or []), "ldd", str(path)], capture_output=True, text=True, check=True)
    libs = {}
    for line in run.stdout.splitlines():
        m = re.match(r"\s*(\S+)(?: => (.+?))? \(0x", line) or re.match(r"\s*(\S+) => (not found)", line)
        if m:
            libs[os.path.basename(m.group(1))] = m.group(2) or m.group(1)
    return libs


@pytest.fixture(scope="module")
def sandbox(sites) -> list[str]:
    """A command prefix that runs its command with Debian's copies hidden: /dev/null is bound over
    the real file of every library the unrepaired module resolves outside SYSTEM."""
    if os.geteuid() != 0 or not shutil.which("unshare"):
        pytest.skip("hiding libraries needs root and unshare (util-linux)")
    deps = _ldd(_module(sites["raw"]))
    hidden = sorted({os.path.realpath(p) for name, p in deps.items() if name not in SYSTEM})
    assert any("libglog" in p for p in hidden) and any("cholmod" in p for p in hidden), deps
    mounts = "".join(f"mount --bind /dev/null '{p}' && " for p in hidden)
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", mounts + 'exec "$@"', "sandbox"]


# Imports `grammar` from argv[1] alone and fits 30 noisy frames of the example walk.
FIT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import numpy as np
    import grammar
    assert grammar.__file__.startswith(sys.argv[1]), grammar.__file__
    truth = grammar.convert_bvh(sys.argv[2]).clip.joints[30:60]
    obs = truth + np.random.default_rng(0).normal(0.0, 0.04, truth.shape)
    r = grammar.fit_joints3d(obs, 30.0, quality="draft")
    err = lambda a: float(np.linalg.norm(a - truth, axis=2).mean())
    print(json.dumps({"fit": err(r.joints), "noise": err(obs)}))
""")


def _fit_in(sandbox: list[str], site: pathlib.Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "PYTHONPATH")}
    return subprocess.run([*sandbox, sys.executable, "-c", FIT, str(site),
                           str(ROOT / "examples" / "cmu_01_01_walk.bvh")],
                          capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("package", ["legacy", "extension"])
def test_bundled_module_fits_with_debians_libraries_hidden(package, sites, sandbox):
    module = _module(sites[package])
    libs = _ldd(module, sandbox)
    assert "not found" not in libs.values(), libs
    vendored = (sites[package] / "grammar_blender.libs").resolve()
    outside = {n: p for n, p in libs.items()
               if n not in SYSTEM and not os.path.realpath(p).startswith(f"{vendored}/")}
    assert not outside, outside
    run = _fit_in(sandbox, sites[package])
    assert run.returncode == 0, run.stderr
    r = json.loads(run.stdout.strip().splitlines()[-1])
    # test_fit.py's bound for the priors: the fit at least a quarter closer to the truth than the noise.
    assert r["fit"] < 0.75 * r["noise"], r


def test_hiding_works_the_unrepaired_module_fails(sites, sandbox):
    run = _fit_in(sandbox, sites["raw"])
    assert run.returncode != 0 and "ImportError" in run.stderr, run.stderr


def test_the_module_is_built_for_the_baseline_without_avx512(sites):
    arch = (sites["legacy"] / "grammar" / "_arch.py").read_text()
    assert 'MARCH = "x86-64-v3"' in arch, arch
    dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(_module(sites["legacy"]))],
                         capture_output=True, text=True, check=True).stdout
    assert "%ymm" in dis and "vfmadd" in dis  # AVX2 and FMA are used: the control
    assert "%zmm" not in dis  # AVX-512 would kill the process on CPUs without it


def test_an_older_cpu_is_refused_by_name(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse sse2 pni ssse3 cx16 sse4_1 sse4_2 popcnt "
                       "lahf_lm avx xsave\n")
    with pytest.raises(ImportError, match=r"x86-64-v3 CPU .*lacks avx2, bmi1, bmi2, f16c, fma, abm, movbe"):
        _cpu.check("x86-64-v3", str(cpuinfo))
    _cpu.check("x86-64-v2", str(cpuinfo))  # that CPU runs a v2 build
