"""A living room lit mostly directly by five area lights of different shapes, sizes,
colours and powers: a warm ceiling panel, a small cool ceiling square, a disk over the
dining table, a narrow bluish strip on the back wall and a small orange uplight by the
sofa. Furniture made of boxes (a table with two chairs, a sofa, a shelf with books and
boxes on the back wall) and a few objects (two balls, a vase, books); diffuse walls, a mildly glossy
wooden floor and table top, a glossy vase. The camera stands inside by the door.
About 2k triangles; issue #20's direct-light benchmark scene.

    ./vpl-render --scene examples/area_lights_room.py   # or import and call build(scene)
"""
import math
import bpy

from scene_parts import (add_camera, black_world, box_quads, diffuse_material, mesh_object, node_material, quads_object,
                         set_output, uv_sphere)

ROOM_X, ROOM_Y, ROOM_Z = 5.0, 4.0, 2.7          # room from (0, 0, 0) to (ROOM_X, ROOM_Y, ROOM_Z)
TABLE = (1.2, 2.4, 1.4, 2.4, 0.75)              # x0, x1, y0, y1, height
# (name, shape, size, size_y, watts, colour, location, rotation): emitting along the light's -Z.
LIGHTS = (
    ("Ceiling panel", "RECTANGLE", 1.2, 0.6, 60.0, (1.0, 0.9, 0.75), (3.3, 2.0, ROOM_Z - 0.01), (0.0, 0.0, 0.0)),
    ("Ceiling square", "SQUARE", 0.3, 0.3, 18.0, (0.8, 0.9, 1.0), (4.3, 0.8, ROOM_Z - 0.01), (0.0, 0.0, 0.0)),
    ("Table disk", "DISK", 0.45, 0.45, 30.0, (1.0, 0.85, 0.65), (1.8, 1.9, 1.75), (0.0, 0.0, 0.0)),
    # On the back wall (y = ROOM_Y), facing the room (-y).
    ("Wall strip", "RECTANGLE", 1.4, 0.08, 12.0, (0.65, 0.8, 1.0), (3.3, ROOM_Y - 0.02, 2.1), (-math.pi / 2, 0.0, 0.0)),
    # An uplight on a stand beside the sofa, facing the ceiling.
    ("Uplight", "DISK", 0.22, 0.22, 10.0, (1.0, 0.6, 0.3), (4.55, 3.55, 1.5), (math.pi, 0.0, 0.0)),
)


def _glossy(name, color, roughness):
    return node_material(name, "ShaderNodeBsdfPrincipled", **{"Base Color": (*color, 1.0), "Roughness": roughness})


def _grid_quads(origin, edge_u, edge_v, nu, nv):
    """Quads tiling origin + [0,1] edge_u + [0,1] edge_v; the normal is edge_u x edge_v."""
    def point(i, j):
        return tuple(origin[k] + edge_u[k] * i / nu + edge_v[k] * j / nv for k in range(3))
    return [[point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1)] for j in range(nv) for i in range(nu)]


def _vase_quads(center, radius, height, segments, taper):
    """An open vase: a tapered side wall, normals outward (its bottom stands on the table)."""
    cx, cy, z0 = center
    ring = [(math.cos(2 * math.pi * s / segments), math.sin(2 * math.pi * s / segments)) for s in range(segments + 1)]
    r0, r1 = radius, radius * taper
    return [[(cx + r0 * c0, cy + r0 * s0, z0), (cx + r0 * c1, cy + r0 * s1, z0),
             (cx + r1 * c1, cy + r1 * s1, z0 + height), (cx + r1 * c0, cy + r1 * s0, z0 + height)]
            for (c0, s0), (c1, s1) in zip(ring, ring[1:])]


def _chair(x, y, facing):
    """Seat, back and four legs of a chair at (x, y); the back on the side `facing` away from (+1/-1 in y)."""
    w, seat = 0.22, 0.45
    quads = box_quads(x - w, x + w, y - w, y + w, seat - 0.05, seat)
    back_y = y - facing * w
    quads += box_quads(x - w, x + w, min(back_y, back_y + facing * 0.05), max(back_y, back_y + facing * 0.05),
                       seat, seat + 0.5)
    for dx in (-w + 0.03, w - 0.03):
        for dy in (-w + 0.03, w - 0.03):
            quads += box_quads(x + dx - 0.025, x + dx + 0.025, y + dy - 0.025, y + dy + 0.025, 0.0, seat - 0.05)
    return quads


def build(scene):
    """Add the room, its furniture, the five area lights and the camera to `scene`."""
    X, Y, Z = ROOM_X, ROOM_Y, ROOM_Z
    walls = diffuse_material("Walls", (0.78, 0.76, 0.72))
    accent = diffuse_material("Accent wall", (0.45, 0.55, 0.6))
    ceiling = diffuse_material("Ceiling", (0.85, 0.85, 0.85))
    floor = _glossy("Floor", (0.42, 0.28, 0.17), 0.35)
    table_top = _glossy("Table top", (0.55, 0.4, 0.25), 0.3)
    wood = diffuse_material("Wood", (0.35, 0.22, 0.12))
    fabric = diffuse_material("Sofa", (0.25, 0.3, 0.45))
    cushions = diffuse_material("Cushions", (0.7, 0.45, 0.2))
    shelf = diffuse_material("Shelf", (0.8, 0.8, 0.78))
    books = diffuse_material("Books", (0.6, 0.12, 0.1))
    boxes = diffuse_material("Boxes", (0.3, 0.5, 0.25))
    vase = _glossy("Vase", (0.1, 0.3, 0.55), 0.15)
    balls = diffuse_material("Balls", (0.85, 0.75, 0.2))

    # The room, facing inward: floor, ceiling, four walls (the back wall y = Y in an accent colour).
    quads_object(scene, "Floor", _grid_quads((0, 0, 0), (X, 0, 0), (0, Y, 0), 10, 8), floor)
    quads_object(scene, "Ceiling", _grid_quads((0, 0, Z), (0, Y, 0), (X, 0, 0), 5, 5), ceiling)
    quads_object(scene, "Walls", _grid_quads((0, 0, 0), (0, 0, Z), (X, 0, 0), 6, 3)          # front (y = 0)
                 + _grid_quads((0, 0, 0), (0, Y, 0), (0, 0, Z), 5, 3)                          # left (x = 0)
                 + _grid_quads((X, 0, 0), (0, 0, Z), (0, Y, 0), 3, 5), walls)                  # right (x = X)
    quads_object(scene, "Back wall", _grid_quads((0, Y, 0), (X, 0, 0), (0, 0, Z), 6, 3), accent)

    # The dining table (glossy top, wooden legs) and two chairs.
    x0, x1, y0, y1, h = TABLE
    quads_object(scene, "Table top", box_quads(x0, x1, y0, y1, h - 0.04, h), table_top)
    legs = []
    for lx in (x0 + 0.05, x1 - 0.1):
        for ly in (y0 + 0.05, y1 - 0.1):
            legs += box_quads(lx, lx + 0.05, ly, ly + 0.05, 0.0, h - 0.04)
    legs += _chair(1.55, y0 - 0.3, 1) + _chair(2.05, y1 + 0.3, -1)
    quads_object(scene, "Table legs and chairs", legs, wood)

    # A sofa against the right wall: base, back, arms; two cushions.
    sx0, sx1, sy0, sy1 = X - 0.9, X - 0.05, 1.2, 3.2
    sofa = (box_quads(sx0, sx1, sy0, sy1, 0.0, 0.42) + box_quads(X - 0.25, sx1, sy0, sy1, 0.42, 0.85)
            + box_quads(sx0, X - 0.25, sy0, sy0 + 0.18, 0.42, 0.62) + box_quads(sx0, X - 0.25, sy1 - 0.18, sy1, 0.42, 0.62))
    quads_object(scene, "Sofa", sofa, fabric)
    quads_object(scene, "Cushions", box_quads(X - 0.42, X - 0.26, 1.55, 2.05, 0.42, 0.8)
                 + box_quads(X - 0.42, X - 0.26, 2.35, 2.85, 0.42, 0.8), cushions)
    # The uplight's stand.
    quads_object(scene, "Lamp stand", box_quads(4.52, 4.58, 3.52, 3.58, 0.0, 1.48)
                 + box_quads(4.42, 4.68, 3.42, 3.68, 0.0, 0.03), wood)

    # A shelf against the back wall: sides and five boards, books and boxes on them.
    fx0, fx1, fy0, fy1 = 0.35, 1.55, Y - 0.4, Y - 0.02
    unit = box_quads(fx0, fx0 + 0.03, fy0, fy1, 0.0, 1.9) + box_quads(fx1 - 0.03, fx1, fy0, fy1, 0.0, 1.9)
    for z in (0.05, 0.5, 0.95, 1.4, 1.87):
        unit += box_quads(fx0 + 0.03, fx1 - 0.03, fy0, fy1, z, z + 0.03)
    quads_object(scene, "Shelf", unit, shelf)
    book_quads = []
    for k in range(9):
        x = fx0 + 0.08 + 0.05 * k
        book_quads += box_quads(x, x + 0.04, fy0 + 0.06, fy1 - 0.06, 0.53, 0.53 + 0.22 + 0.03 * (k % 3))
    for k in range(6):
        x = fx0 + 0.55 + 0.06 * k
        book_quads += box_quads(x, x + 0.05, fy0 + 0.05, fy1 - 0.05, 1.43, 1.43 + 0.2 + 0.04 * (k % 2))
    book_quads += box_quads(1.9, 2.2, 2.05, 2.3, h, h + 0.05)                  # a stack of books on the table
    quads_object(scene, "Books", book_quads, books)
    quads_object(scene, "Boxes", box_quads(fx0 + 0.6, fx0 + 0.95, fy0 + 0.05, fy1 - 0.05, 0.53, 0.8)
                 + box_quads(fx0 + 0.1, fx0 + 0.5, fy0 + 0.05, fy1 - 0.05, 0.98, 1.2)
                 + box_quads(2.7, 3.1, Y - 0.5, Y - 0.1, 0.0, 0.4) + box_quads(2.75, 3.05, Y - 0.45, Y - 0.15, 0.4, 0.62),
                 boxes)

    # Objects: a glossy vase on the table, two balls (one on the table, one on the floor).
    quads_object(scene, "Vase", _vase_quads((1.6, 2.0, h), 0.08, 0.3, 24, taper=0.6), vase)
    verts, faces = [], []
    uv_sphere((2.15, 1.7, h + 0.09), 0.09, 10, 20, verts, faces)
    uv_sphere((3.2, 0.9, 0.15), 0.15, 12, 24, verts, faces)
    mesh_object(scene, "Balls", verts, faces, balls)

    for name, shape, size, size_y, watts, color, location, rotation in LIGHTS:
        light = bpy.data.lights.new(name, "AREA")
        light.shape = shape
        light.size, light.size_y = size, size_y
        light.energy = watts
        light.color = color
        obj = bpy.data.objects.new(name, light)
        obj.location, obj.rotation_euler = location, rotation
        scene.collection.objects.link(obj)

    add_camera(scene, (0.25, 0.25, 1.65), (math.radians(76.0), 0.0, math.radians(-46.0)), lens=16.0)
    black_world(scene)
    set_output(scene, 320, 240)
    return scene
