"""Blender check of a rigged avatar GLB (run by Blender: ``blender -b --factory-startup --python
scripts/blender_check_glb.py -- FILE.glb [BONE]``).

Imports the file with Blender's own glTF importer and prints one line ``MGT_BLENDER {json}``: the armature and its
bone count, the skinned mesh (vertex count, vertex groups, armature modifier), the base-colour image of its
material (size), the evaluated mesh's bounding box (Blender's Z-up world) and the effect of posing ``BONE``
(default ``lowerleg01.L``) by 60 degrees: the largest displacement of the evaluated mesh and that of the vertices
the bone does not influence.
"""

import json
import math
import sys

import bpy
import mathutils
import numpy

if "bool" not in numpy.__dict__:  # Blender 3.4's glTF importer uses numpy.bool, gone since numpy 1.24 (Debian 12's)
    numpy.bool = bool


def main(path: str, bone: str) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    out = {"armatures": len(arms), "meshes": len(meshes)}
    if not arms or not meshes:
        return out
    arm, mesh = arms[0], meshes[0]
    out["bones"] = len(arm.data.bones)
    out["vertices"] = len(mesh.data.vertices)
    out["vertex_groups"] = len(mesh.vertex_groups)
    out["armature_modifier"] = any(m.type == "ARMATURE" and m.object == arm for m in mesh.modifiers)
    images = []
    for slot in mesh.material_slots:
        mat = slot.material
        if mat is None or not mat.use_nodes:
            continue
        for node in mat.node_tree.nodes:
            if node.type == "TEX_IMAGE" and node.image is not None:
                images.append(list(node.image.size))
    out["images"] = images
    dg = bpy.context.evaluated_depsgraph_get()

    def positions():
        ev = mesh.evaluated_get(dg)
        m = ev.to_mesh()
        p = [tuple(ev.matrix_world @ v.co) for v in m.vertices]
        ev.to_mesh_clear()
        return p

    before = positions()
    out["bbox"] = [[min(p[k] for p in before) for k in range(3)], [max(p[k] for p in before) for k in range(3)]]
    out["bone_found"] = bone in arm.pose.bones
    if not out["bone_found"]:
        return out
    pb = arm.pose.bones[bone]
    pb.rotation_mode = "QUATERNION"
    pb.rotation_quaternion = mathutils.Quaternion((1.0, 0.0, 0.0), math.radians(60.0)) @ pb.rotation_quaternion
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    after = positions()
    moved = [math.dist(a, b) for a, b in zip(before, after, strict=True)]
    names = {g.index: g.name for g in mesh.vertex_groups}
    sub = {bone} | {c.name for c in arm.data.bones[bone].children_recursive}
    free = [d for v, d in zip(mesh.data.vertices, moved, strict=True)
            if not any(names[g.group] in sub and g.weight > 0 for g in v.groups)]
    out["max_moved_m"] = max(moved)
    out["moved_vertices"] = sum(d > 1e-3 for d in moved)
    out["uninfluenced_max_moved_m"] = max(free) if free else 0.0
    return out


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    result = main(argv[0], argv[1] if len(argv) > 1 else "lowerleg01.L")
    print("MGT_BLENDER " + json.dumps(result), flush=True)
