"""GraMMaR for Blender: ground-aware 3D human motion from keypoint tracks.

A thin UI over the `grammar` package: File > Import > GraMMaR Track, and the GraMMaR tab in the
3D View's sidebar (Reconstruct; Retarget to Your Rig, Export FBX / BVH). Scripts:
`bpy.ops.grammar.reconstruct(filepath=...)`, or the synchronous `grammar_blender.reconstruct(...)` (api.py), which also works under `blender -b`;
`grammar_blender.retarget(source, target)` and `bpy.ops.grammar.retarget(source=, target=)` carry a
result onto another armature (rig.py).
In Blender 4.2 and later the add-on is an extension whose bundled wheel provides `grammar`; the
legacy package for older Blender carries it unpacked in `vendor/`.
"""
bl_info = {
    "name": "GraMMaR",
    "author": "GraMMaR for Blender developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > GraMMaR; File > Import > GraMMaR Track",
    "description": "Clean, ground-aware 3D human motion from keypoint tracks",
    "category": "Animation",
}

import os
import sys

_vendor = os.path.join(os.path.dirname(os.path.abspath(__file__)), "vendor")
if os.path.isdir(_vendor) and _vendor not in sys.path:
    sys.path.insert(0, _vendor)

from . import ops, props, rig_ops, ui  # noqa: E402
from .preview import render_preview  # noqa: E402,F401
from .api import import_result, import_results, reconstruct, refit_range, write_track  # noqa: E402,F401
from .rig import export_motion, proposed_map, retarget, retarget_report  # noqa: E402,F401

_modules = (props, ops, ui, rig_ops)


def register():
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
