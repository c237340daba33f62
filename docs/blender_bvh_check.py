"""Import a mocapcam BVH with Blender's own BVH importer and render some of its frames.

    blender -b --python docs/blender_bvh_check.py -- FILE.bvh OUT_PREFIX 10,60,110

Every bone gets a cylinder (bone-parented, so it follows the animation), a ground plane sits
at Y = 0 of the BVH world (Blender's Z = 0) with the pelvis trajectory drawn on it in red,
and a camera 4.5 m away on the video camera's side (the BVH world's +Z), a little to the
right and above, follows the pelvis. Writes
OUT_PREFIX-<frame>.png (Cycles on the CPU: no display needed).
"""

import math
import sys

import bpy
from mathutils import Vector

argv = sys.argv[sys.argv.index("--") + 1 :]
bvh, prefix, frames = argv[0], argv[1], [int(f) for f in argv[2].split(",")]

bpy.ops.wm.read_factory_settings(use_empty=True)
# Debian's Blender 3.4.1 runs on Python 3.11, where the BVH add-on's open(path, "rU") fails
# ("invalid mode: 'rU'", the add-on's bug, not the file's): give the add-on an open()
# without the removed "U".
import builtins

import io_anim_bvh.import_bvh as _bvh_addon


def _open_without_u(f, mode="r", *a, **k):
    return builtins.open(f, mode.replace("U", ""), *a, **k)


_bvh_addon.open = _open_without_u
bpy.ops.import_anim.bvh(
    filepath=bvh, global_scale=0.01, axis_forward="-Z", axis_up="Y",
    update_scene_fps=True, update_scene_duration=True,
)  # fmt: skip
scene = bpy.context.scene
arm = next(o for o in scene.objects if o.type == "ARMATURE")
print(f"imported {arm.name}: {len(arm.data.bones)} bones, frames {scene.frame_start}-"
      f"{scene.frame_end}, {scene.render.fps} fps")  # fmt: skip

mat = bpy.data.materials.new("bone")
mat.diffuse_color = (0.9, 0.45, 0.1, 1.0)
for b in arm.data.bones:
    bpy.ops.mesh.primitive_cylinder_add(radius=0.035, depth=b.length, vertices=12)
    c = bpy.context.object
    c.data.materials.append(mat)
    c.parent, c.parent_type, c.parent_bone = arm, "BONE", b.name
    c.rotation_euler = (math.pi / 2, 0.0, 0.0)  # the cylinder's Z along the bone's Y
    c.location = (0.0, -b.length / 2, 0.0)  # bone parenting puts the origin at the tail

pelvis = []
for f in range(scene.frame_start, scene.frame_end + 1, 5):
    scene.frame_set(f)
    pelvis.append(arm.matrix_world @ arm.pose.bones[0].head)
centre = sum(pelvis, Vector()) / len(pelvis)
span = max((p - centre).length for p in pelvis)
print("pelvis trajectory centre", tuple(round(v, 2) for v in centre), "radius", round(span, 2))

bpy.ops.mesh.primitive_plane_add(size=40.0, location=(centre.x, centre.y, 0.0))
ground = bpy.data.materials.new("ground")
ground.diffuse_color = (0.6, 0.6, 0.6, 1.0)
bpy.context.object.data.materials.append(ground)

# the pelvis trajectory as a line on the ground
curve = bpy.data.curves.new("trajectory", "CURVE")
curve.dimensions, curve.bevel_depth = "3D", 0.015
spline = curve.splines.new("POLY")
spline.points.add(len(pelvis) - 1)
for pt, p in zip(spline.points, pelvis):
    pt.co = (p.x, p.y, 0.005, 1.0)
line = bpy.data.objects.new("trajectory", curve)
scene.collection.objects.link(line)
red = bpy.data.materials.new("trajectory")
red.diffuse_color = (0.8, 0.1, 0.1, 1.0)
curve.materials.append(red)

# a camera 4.5 m from the pelvis on the video camera's side (BVH +Z = Blender -Y),
# a little to the side and above, following the pelvis
bpy.ops.object.empty_add(location=centre)
target = bpy.context.object
bpy.ops.object.camera_add(location=(0.0, 0.0, 0.0))
cam = bpy.context.object
cam.data.lens = 35
track = cam.constraints.new("TRACK_TO")
track.target, track.track_axis, track.up_axis = target, "TRACK_NEGATIVE_Z", "UP_Y"
scene.camera = cam
bpy.ops.object.light_add(type="SUN", location=(0.0, 0.0, 10.0), rotation=(0.6, 0.2, 0.3))
bpy.context.object.data.energy = 4.0
world = bpy.data.worlds.new("w")
world.color = (0.8, 0.85, 0.9)
scene.world = world

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 8
scene.cycles.use_denoising = False
scene.render.resolution_x, scene.render.resolution_y = 480, 360
for f in frames:
    scene.frame_set(f)
    head = arm.matrix_world @ arm.pose.bones[0].head
    target.location = head
    cam.location = head + Vector((1.8, -4.2, 0.6))
    print(f"frame {f}: pelvis at {tuple(round(v, 3) for v in head)} m (Blender Z up)")
    scene.render.filepath = f"{prefix}-{f}.png"
    bpy.ops.render.render(write_still=True)
