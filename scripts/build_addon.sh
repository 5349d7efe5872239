#!/usr/bin/env bash
# Builds the Blender add-on's two packages into build/addon/:
#   grammar_blender-<v>.zip         the Blender 4.2+ extension (blender_manifest.toml, the wheel in wheels/)
#   grammar_blender-<v>-legacy.zip  the add-on for Blender 3.4 to 4.1 (bl_info; the wheel unpacked in vendor/)
# The wheel is `pip wheel .` (CPU baseline x86-64-v3, cmake/grammar_arch.cmake) made self-contained
# by `auditwheel repair`: Ceres, glog, gflags, SuiteSparse, BLAS/LAPACK, libgfortran and libgomp are
# copied into grammar_blender.libs/ beside grammar/ and found through the module's RPATH. The
# manylinux tag comes from the wheel name in blender_manifest.toml; build/addon/raw/ keeps the
# wheel before the repair (tests/python/test_wheel.py's negative control).
# The extension also bundles the video detector's wheels (requirements-detect.txt for CPython 3.11
# on manylinux, less numpy: Blender's own numpy 1.x serves), downloaded once into
# build/addon/detect-wheels and added to the zipped manifest's `wheels`; grammar.detect runs them in
# Blender's Python. The legacy package leaves them out (Blender 3.4's Python is Debian's or
# Blender's own 3.10): there the detector is scripts/install_detector.sh's environment.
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

detect="$out/detect-wheels"
if ! cmp -s requirements-detect.txt "$detect/requirements-detect.txt"; then  # once per list
  rm -rf "$detect" && mkdir -p "$detect"
  grep -v '^numpy' requirements-detect.txt > "$out/detect-requirements.txt"
  "$PY" -m pip download -q --disable-pip-version-check --no-deps --only-binary :all: --python-version 3.11 \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform any -r "$out/detect-requirements.txt" -d "$detect"
  cp requirements-detect.txt "$detect/requirements-detect.txt"
fi

"$PY" - "$out" "$version" "$wheel_name" "$detect" <<'PY'
import pathlib, re, sys, zipfile
out, version, wheel, detect = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3], pathlib.Path(sys.argv[4])
src = pathlib.Path("addon/grammar_blender")
files = sorted(p for p in src.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
bundled = sorted(detect.glob("*.whl"))
manifest = (src / "blender_manifest.toml").read_text()
listed = ", ".join(f'"./wheels/{w}"' for w in [wheel] + [b.name for b in bundled])
manifest, n = re.subn(r"^wheels = \[.*\]$", f"wheels = [{listed}]", manifest, flags=re.M)
assert n == 1, "blender_manifest.toml: no one-line `wheels = [...]` to extend"
with zipfile.ZipFile(out / f"grammar_blender-{version}.zip", "w", zipfile.ZIP_DEFLATED) as z:
    for p in files:
        if p.name == "blender_manifest.toml":
            z.writestr("blender_manifest.toml", manifest)
        else:
            z.write(p, p.relative_to(src).as_posix())
    z.write(out / "wheels" / wheel, f"wheels/{wheel}")
    for b in bundled:  # wheels are zips already
        z.write(b, f"wheels/{b.name}", compress_type=zipfile.ZIP_STORED)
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
