"""Installing the add-on from its built package into the running Blender, as a user does:
the 4.2+ extension under Blender 4.2 and later, the legacy zip before. Shared by the tests,
bench/blender_keys.py and scripts/blender_example.py."""
from __future__ import annotations

import importlib
import os
import pathlib

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[1]
VERSION = "0.1.0"


def package_path() -> pathlib.Path:
    """The package this Blender takes, in $GRAMMAR_ADDON_DIR or build/addon (scripts/build_addon.sh)."""
    folder = pathlib.Path(os.environ.get("GRAMMAR_ADDON_DIR", ROOT / "build" / "addon"))
    legacy = bpy.app.version < (4, 2, 0)
    return folder / f"grammar_blender-{VERSION}{'-legacy' if legacy else ''}.zip"


def install_addon():
    """Installs and enables the add-on; returns its module."""
    package = package_path()
    if not package.exists():
        raise FileNotFoundError(f"{package} is missing: run scripts/build_addon.sh first")
    if bpy.app.version < (4, 2, 0):
        bpy.ops.preferences.addon_install(filepath=str(package), overwrite=True)
        bpy.ops.preferences.addon_enable(module="grammar_blender")
        return importlib.import_module("grammar_blender")
    bpy.ops.extensions.package_install_files(filepath=str(package), repo="user_default", enable_on_install=True)
    return importlib.import_module("bl_ext.user_default.grammar_blender")
