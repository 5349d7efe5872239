#!/usr/bin/env bash
# Builds the Blender add-on's two packages into build/addon/:
#   grammar_blender-<v>.zip         the Blender 4.2+ extension (blender_manifest.toml, the wheel in wheels/)
#   grammar_blender-<v>-legacy.zip  the add-on for Blender 3.4 to 4.1 (bl_info; the wheel unpacked in vendor/)
# The wheel is `pip wheel .` (CPU baseline x86-64-v3, cmake/grammar_arch.cmake) made self-contained
# by `auditwheel repair`: Ceres, glog, gflags, SuiteSparse, BLAS/LAPACK, libgfortran and libgomp are
# copied into grammar_blender.libs/ beside grammar/ and found through the module's RPATH. The
# manylinux tag comes from the wheel name in blender_manifest.toml; build/addon/raw/ keeps the
# wheel before the repair (tests/python/test_wheel.py's negative control).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-python3}"
out=build/addon
version=$(sed -n 's/^version = "\(.*\)"/\1/p' addon/grammar_blender/blender_manifest.toml)
wheel_name=$(sed -n 's|^wheels = \["./wheels/\(.*\)"\]|\1|p' addon/grammar_blender/blender_manifest.toml)
plat=${wheel_name##*-}; plat=${plat%.whl}  # e.g. manylinux_2_36_x86_64
rm -rf "$out/stage" "$out/raw" "$out/wheels" && mkdir -p "$out/raw" "$out/wheels"
"$PY" -m pip wheel -q --disable-pip-version-check --no-deps --no-build-isolation -w "$out/raw" .
"$PY" -m auditwheel repair --plat "$plat" -w "$out/wheels" "$out"/raw/*.whl
[ -f "$out/wheels/$wheel_name" ] || { echo "build_addon: auditwheel made $(ls "$out/wheels"), the manifest names $wheel_name" >&2; exit 1; }

"$PY" - "$out" "$version" "$wheel_name" <<'PY'
import pathlib, sys, zipfile
out, version, wheel = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3]
src = pathlib.Path("addon/grammar_blender")
files = sorted(p for p in src.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
with zipfile.ZipFile(out / f"grammar_blender-{version}.zip", "w", zipfile.ZIP_DEFLATED) as z:
    for p in files:
        z.write(p, p.relative_to(src).as_posix())
    z.write(out / "wheels" / wheel, f"wheels/{wheel}")
with zipfile.ZipFile(out / f"grammar_blender-{version}-legacy.zip", "w", zipfile.ZIP_DEFLATED) as z:
    for p in files:
        if p.name != "blender_manifest.toml":
            z.write(p, f"grammar_blender/{p.relative_to(src).as_posix()}")
    # The package and the libraries auditwheel vendored beside it (the module's RPATH is
    # $ORIGIN/../grammar_blender.libs), so both land in vendor/.
    with zipfile.ZipFile(out / "wheels" / wheel) as w:
        for name in w.namelist():
            if name.startswith(("grammar/", "grammar_blender.libs/")):
                z.writestr(f"grammar_blender/vendor/{name}", w.read(name))
print(f"wrote {out}/grammar_blender-{version}.zip and grammar_blender-{version}-legacy.zip")
PY
