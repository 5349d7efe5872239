"""What differs between the Blender versions the add-on supports (3.4 to 5.x), in one place.

Blender 4.4 made actions layered (layers, strips, slots, channel bags) and 5.0 removed the old
`Action.fcurves`; before 4.4 an action is a flat list of F-curves.
"""
from __future__ import annotations

import bpy

LAYERED_ACTIONS = bpy.app.version >= (4, 4, 0)


def new_action(obj: bpy.types.Object, name: str):
    """A new action assigned to obj; returns (action, fcurves), fcurves being where new F-curves go
    (`fcurves.new(data_path, index=, group_name|action_group=)` through `new_fcurve`)."""
    action = bpy.data.actions.new(name)
    obj.animation_data_create()
    if LAYERED_ACTIONS:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        strip = action.layers.new("Layer").strips.new(type="KEYFRAME")
        channels = strip.channelbag(slot, ensure=True)
        obj.animation_data.action = action
        obj.animation_data.action_slot = slot
        return action, channels.fcurves
    obj.animation_data.action = action
    return action, action.fcurves


def new_fcurve(fcurves, data_path: str, index: int, group: str):
    if LAYERED_ACTIONS:
        return fcurves.new(data_path, index=index, group_name=group)
    return fcurves.new(data_path, index=index, action_group=group)


def action_fcurves(obj: bpy.types.Object):
    """The F-curves animating obj (empty when it has no action)."""
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return []
    if LAYERED_ACTIONS:
        from bpy_extras import anim_utils
        channels = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
        return list(channels.fcurves) if channels else []
    return list(ad.action.fcurves)


def action_fcurves_of(action):
    """The F-curves of an action for its first slot (all of them before 4.4)."""
    if LAYERED_ACTIONS:
        from bpy_extras import anim_utils
        if not action.slots:
            return []
        channels = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
        return list(channels.fcurves) if channels else []
    return list(action.fcurves)


