"""A glossy kitchen-like room: a counter run of diffuse cabinets under a glossy stone
worktop, a glossy wooden floor, wall cabinets, a few glossy bowls, lit by a window (an
area light in the side wall) and a ceiling light. Glossy receivers close to diffuse
walls are where clamped VPLs lose energy and local VPLs have to put it back
(Davidovic et al. 2010 benchmark on a kitchen for this reason). ~2.7k triangles.

    ./vpl-render --scene examples/glossy_kitchen.py   # or import and call build(scene)
"""
import math
import bpy

from scene_parts import add_camera, black_world, diffuse_material, mesh_object, node_material, set_output, uv_sphere

ROOM_X, ROOM_Y, ROOM_Z = 4.0, 3.2, 2.6           # room from (0, 0, 0) to (ROOM_X, ROOM_Y, ROOM_Z)
COUNTER_DEPTH, COUNTER_HEIGHT, WORKTOP = 0.6, 0.86, 0.04
WINDOW_Y0, WINDOW_Y1, WINDOW_Z0, WINDOW_Z1 = 0.9, 2.1, 1.05, 2.15   # in the x = 0 wall


def _glossy(name, color, roughness, metallic=0.0):
    return node_material(name, "ShaderNodeBsdfPrincipled", **{"Base Color": (*color, 1.0), "Roughness": roughness,
                                                               "Metallic": metallic})


def _grid(origin, edge_u, edge_v, nu, nv, verts, faces):
    """A quad grid spanning origin + [0,1] edge_u + [0,1] edge_v; the normal is edge_u x edge_v."""
    base = len(verts)
    for j in range(nv + 1):
        for i in range(nu + 1):
            verts.append(tuple(origin[k] + edge_u[k] * i / nu + edge_v[k] * j / nv for k in range(3)))
    for j in range(nv):
        for i in range(nu):
            a = base + j * (nu + 1) + i
            faces.append((a, a + 1, a + nu + 2, a + nu + 1))


def _box(x0, x1, y0, y1, z0, z1, verts, faces):
    """An axis-aligned box with outward normals."""
    corners = [(x, y, z) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    base = len(verts)
    verts.extend(corners)
    for quad in ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)):
        faces.append(tuple(base + q for q in quad))


def build(scene):
    """Add the kitchen, its two lights and the camera to `scene`."""
    X, Y, Z = ROOM_X, ROOM_Y, ROOM_Z
    walls = diffuse_material("Walls", (0.75, 0.73, 0.7))
    cabinet = diffuse_material("Cabinets", (0.55, 0.42, 0.3))
    cabinet_doors = diffuse_material("Cabinet doors", (0.72, 0.7, 0.62))
    handles = _glossy("Handles", (0.8, 0.8, 0.8), 0.3, metallic=1.0)
    worktop = _glossy("Worktop", (0.08, 0.08, 0.09), 0.2)
    floor = _glossy("Floor", (0.45, 0.3, 0.18), 0.3)
    bowls = _glossy("Bowls", (0.7, 0.15, 0.1), 0.25)

    verts, faces = [], []
    _grid((0, 0, 0), (X, 0, 0), (0, Y, 0), 24, 18, verts, faces)
    mesh_object(scene, "Floor", verts, faces, floor)

    # Walls and ceiling face into the room; the x = 0 wall leaves a hole for the window.
    verts, faces = [], []
    _grid((0, 0, Z), (0, Y, 0), (X, 0, 0), 4, 4, verts, faces)                   # ceiling
    _grid((0, Y, 0), (X, 0, 0), (0, 0, Z), 8, 5, verts, faces)                   # back wall (y = Y)
    _grid((0, 0, 0), (0, 0, Z), (X, 0, 0), 8, 5, verts, faces)                   # front wall (y = 0)
    _grid((X, 0, 0), (0, 0, Z), (0, Y, 0), 6, 5, verts, faces)                   # right wall (x = X)
    for y0, y1, z0, z1 in ((0, WINDOW_Y0, 0, Z), (WINDOW_Y1, Y, 0, Z),
                           (WINDOW_Y0, WINDOW_Y1, 0, WINDOW_Z0), (WINDOW_Y0, WINDOW_Y1, WINDOW_Z1, Z)):
        _grid((0, y0, z0), (0, y1 - y0, 0), (0, 0, z1 - z0), 2, 2, verts, faces)  # left wall (x = 0)
    # The window reveal: a shallow box behind the opening, closed by the emitter.
    depth = 0.2
    _grid((-depth, WINDOW_Y0, WINDOW_Z0), (depth, 0, 0), (0, WINDOW_Y1 - WINDOW_Y0, 0), 1, 2, verts, faces)
    _grid((-depth, WINDOW_Y0, WINDOW_Z1), (0, WINDOW_Y1 - WINDOW_Y0, 0), (depth, 0, 0), 2, 1, verts, faces)
    _grid((-depth, WINDOW_Y0, WINDOW_Z0), (0, 0, WINDOW_Z1 - WINDOW_Z0), (depth, 0, 0), 2, 1, verts, faces)
    _grid((-depth, WINDOW_Y1, WINDOW_Z0), (depth, 0, 0), (0, 0, WINDOW_Z1 - WINDOW_Z0), 1, 2, verts, faces)
    mesh_object(scene, "Walls", verts, faces, walls)

    # Counter run along the back wall: carcasses, doors with handles, a worktop.
    carcass, doors, pulls = ([], []), ([], []), ([], [])
    run_x0, run_x1, units = 0.9, X - 0.05, 5
    unit = (run_x1 - run_x0) / units
    y_front = Y - COUNTER_DEPTH
    for k in range(units):
        x0 = run_x0 + k * unit
        _box(x0, x0 + unit, y_front, Y, 0.1, COUNTER_HEIGHT, *carcass)
        _box(x0 + 0.01, x0 + unit - 0.01, y_front - 0.02, y_front, 0.12, COUNTER_HEIGHT - 0.02, *doors)
        _box(x0 + unit / 2 - 0.08, x0 + unit / 2 + 0.08, y_front - 0.05, y_front - 0.02,
             COUNTER_HEIGHT - 0.12, COUNTER_HEIGHT - 0.09, *pulls)
    for k in range(units - 1):                                                   # wall cabinets
        x0 = run_x0 + (k + 0.5) * unit
        _box(x0, x0 + unit, Y - 0.35, Y, 1.5, 2.2, *carcass)
        _box(x0 + 0.01, x0 + unit - 0.01, Y - 0.37, Y - 0.35, 1.52, 2.18, *doors)
        _box(x0 + unit / 2 - 0.015, x0 + unit / 2 + 0.015, Y - 0.4, Y - 0.37, 1.55, 1.7, *pulls)
    mesh_object(scene, "Cabinets", *carcass, cabinet)
    mesh_object(scene, "Cabinet doors", *doors, cabinet_doors)
    mesh_object(scene, "Handles", *pulls, handles)

    verts, faces = [], []
    top = COUNTER_HEIGHT + WORKTOP
    _grid((run_x0 - 0.02, y_front - 0.04, top), (run_x1 - run_x0 + 0.02, 0, 0), (0, COUNTER_DEPTH + 0.04, 0),
          36, 6, verts, faces)
    _grid((run_x0 - 0.02, y_front - 0.04, COUNTER_HEIGHT), (run_x1 - run_x0 + 0.02, 0, 0), (0, 0, WORKTOP),
          36, 1, verts, faces)
    mesh_object(scene, "Worktop", verts, faces, worktop)

    verts, faces = [], []
    for cx, r in ((1.6, 0.14), (2.05, 0.1), (3.1, 0.16)):
        uv_sphere((cx, Y - 0.3, top + 0.45 * r), r, 8, 16, verts, faces, squash=0.45)
    mesh_object(scene, "Bowls", verts, faces, bowls)

    window = bpy.data.lights.new("Window", "AREA")
    window.shape = "RECTANGLE"
    window.size, window.size_y = WINDOW_Z1 - WINDOW_Z0, WINDOW_Y1 - WINDOW_Y0
    window.energy = 100.0
    window.color = (1.0, 0.95, 0.88)
    window_obj = bpy.data.objects.new("Window", window)
    window_obj.location = (-depth + 0.01, (WINDOW_Y0 + WINDOW_Y1) / 2, (WINDOW_Z0 + WINDOW_Z1) / 2)
    window_obj.rotation_euler = (0.0, -math.pi / 2, 0.0)           # emit along +x (local -z); local x is world z
    window_obj.visible_camera = True        # seen through the window (new light objects are hidden from the camera)
    scene.collection.objects.link(window_obj)

    ceiling = bpy.data.lights.new("Ceiling light", "AREA")
    ceiling.shape = "SQUARE"
    ceiling.size = 0.5
    ceiling.energy = 40.0
    ceiling_obj = bpy.data.objects.new("Ceiling light", ceiling)
    ceiling_obj.location = (X / 2, Y / 2, Z - 0.01)
    scene.collection.objects.link(ceiling_obj)

    add_camera(scene, (X - 0.35, 0.3, 1.65), (math.radians(78.0), 0.0, math.radians(37.0)), lens=22.0)
    black_world(scene)
    set_output(scene, 320, 240)
    return scene
