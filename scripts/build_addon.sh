#!/usr/bin/env bash
# Builds the Blender add-on's two packages into build/addon/:
#   grammar_blender-<v>.zip         the Blender 4.2+ extension (blender_manifest.toml, the wheel in wheels/)
#   grammar_blender-<v>-legacy.zip  the add-on for Blender 3.4 to 4.1 (bl_info; the wheel unpacked in vendor/)
# The wheel is `pip wheel .` (tuned for this CPU; GRAMMAR_PORTABLE=1 builds one for any x86-64).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-python3}"
out=build/addon
version=$(sed -n 's/^version = "\(.*\)"/\1/p' addon/grammar_blender/blender_manifest.toml)
wheel_name=$(sed -n 's|^wheels = \["./wheels/\(.*\)"\]|\1|p' addon/grammar_blender/blender_manifest.toml)
arch=()
[ "${GRAMMAR_PORTABLE:-0}" = 1 ] && arch=(-Ccmake.define.GRAMMAR_NATIVE_ARCH=OFF)
rm -rf "$out/stage" && mkdir -p "$out/wheels"
"$PY" -m pip wheel -q --disable-pip-version-check --no-deps --no-build-isolation "${arch[@]}" -w "$out/wheels" .
[ -f "$out/wheels/$wheel_name" ] || { echo "build_addon: pip made $(ls "$out/wheels"), the manifest names $wheel_name" >&2; exit 1; }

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
    with zipfile.ZipFile(out / "wheels" / wheel) as w:
        for name in w.namelist():
            if name.startswith("grammar/"):
                z.writestr(f"grammar_blender/vendor/{name}", w.read(name))
print(f"wrote {out}/grammar_blender-{version}.zip and grammar_blender-{version}-legacy.zip")
PY
