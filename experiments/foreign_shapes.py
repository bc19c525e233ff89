"""Part-labelled test objects built outside `jaxgrasp.world.shapes`: a generalisation probe.

The world's generator draws each class from one parametric family (a mug is a lathed vessel with
a swept round handle of radius 5-8 mm, etc.), so held-out seeds of that generator only test
interpolation inside it. These builders use other primitives (trimesh's cylinders, annuli, boxes
and capsules), other part shapes (a mug's squared handle, a bottle's long straight neck, a box
handle on a hammer with a round head) and proportions outside the generator's ranges. They are
never used for training. Each object rests on z = 0, centred over the origin, as
`shapes.make_object` leaves its objects.

    from experiments.foreign_shapes import FOREIGN, make_foreign
    obj = make_foreign("mug", np.random.default_rng(0))
"""

from __future__ import annotations

import numpy as np
import trimesh

from jaxgrasp.world import catalog, shapes


def _cylinder(radius, z0, z1, sections=32):
    return trimesh.creation.cylinder(radius, z1 - z0, sections=sections).apply_translation(
        [0, 0, (z0 + z1) / 2])


def _box(extents, centre):
    return trimesh.creation.box(extents).apply_translation(centre)


def _capsule_x(radius, x0, x1, z):
    """A capsule along x from x0 to x1 (cap centres) at height z."""
    cap = trimesh.creation.capsule(height=x1 - x0, radius=radius, count=[16, 16])
    cap.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return cap.apply_translation([(x0 + x1) / 2, 0, z])


def _mug(r):
    """Wide, low body (radius 43-50 mm; the generator's: 35-42) and a squared handle of boxes."""
    radius, height = r.uniform(0.043, 0.05), r.uniform(0.075, 0.095)
    wall = 0.005
    body = [(trimesh.creation.annulus(radius - wall, radius, height, sections=40)
             .apply_translation([0, 0, height / 2]), "body"),
            (_cylinder(radius - wall / 2, 0, 0.006), "body")]
    reach, t = r.uniform(0.022, 0.032), r.uniform(0.009, 0.013)
    z0, z1 = height * r.uniform(0.15, 0.25), height * r.uniform(0.75, 0.85)
    x0 = radius - wall / 2
    handle = [(_box([reach + t, t, t], [x0 + (reach + t) / 2, 0, z]), "handle") for z in (z0, z1)]
    handle.append((_box([t, t, z1 - z0 + t], [x0 + reach + t / 2, 0, (z0 + z1) / 2]), "handle"))
    return body + handle


def _cup(r):
    """Straight, wide cup (radius 38-45 mm; the generator's: 30-36) with a thick wall."""
    radius, height = r.uniform(0.038, 0.045), r.uniform(0.07, 0.09)
    wall = 0.006
    rim = r.uniform(0.2, 0.3) * height
    split = height - rim
    return [(trimesh.creation.annulus(radius - wall, radius, height, sections=40)
             .apply_translation([0, 0, height / 2]), (split, "body", "rim")),
            (_cylinder(radius - wall / 2, 0, 0.006), "body")]


def _bottle(r):
    """Short, wide body with a flat shoulder and a long straight neck (50-70 mm)."""
    radius, hb = r.uniform(0.035, 0.042), r.uniform(0.09, 0.12)
    rn, neck = r.uniform(0.010, 0.013), r.uniform(0.05, 0.07)
    cap_h = r.uniform(0.018, 0.025)
    return [(_cylinder(radius, 0, hb), "body"),
            (_cylinder(rn, hb - 0.004, hb + neck), "neck"),
            (_cylinder(rn + 0.003, hb + neck - 0.002, hb + neck + cap_h, sections=24), "cap")]


def _hammer(r):
    """A box handle of rectangular section and a round (cylindrical) head."""
    hl, hw, hh = r.uniform(0.25, 0.32), r.uniform(0.02, 0.026), r.uniform(0.028, 0.034)
    head_r, head_len = r.uniform(0.014, 0.018), r.uniform(0.09, 0.11)
    zc = max(head_r, hh / 2)
    handle = _box([hl, hw, hh], [-hl / 2 + 0.005, 0, zc])
    head = trimesh.creation.cylinder(head_r, head_len, sections=24)
    head.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return [(handle, "handle"), (head.apply_translation([0.01, 0, zc]), "head")]


def _knife(r):
    """A round capsule handle and a plain rectangular blade."""
    hl, hr = r.uniform(0.09, 0.11), r.uniform(0.009, 0.012)
    bl, bw, bt = r.uniform(0.12, 0.16), r.uniform(0.02, 0.03), 0.0025
    handle = _capsule_x(hr, -hl, 0.0, hr)
    blade = _box([bl, bw, bt], [bl / 2 + 0.002, 0, hr])
    return [(handle, "handle"), (blade, "blade")]


def _screwdriver(r):
    """A capsule handle and a thin shaft."""
    hl, hr = r.uniform(0.08, 0.1), r.uniform(0.014, 0.018)
    sl, sr = r.uniform(0.09, 0.13), r.uniform(0.0035, 0.0045)
    shaft = trimesh.creation.cylinder(sr, sl, sections=12)
    shaft.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return [(_capsule_x(hr, -hl, 0.0, hr), "handle"),
            (shaft.apply_translation([sl / 2 + hr * 0.5, 0, hr]), "shaft")]


FOREIGN = {"mug": _mug, "cup": _cup, "bottle": _bottle, "hammer": _hammer, "knife": _knife,
           "screwdriver": _screwdriver}


def make_foreign(class_name: str, rng: np.random.Generator) -> shapes.PartMesh:
    """One foreign instance of `class_name` (a key of FOREIGN), resting on z = 0."""
    if class_name not in FOREIGN:
        raise ValueError(f"class_name: expected one of {sorted(FOREIGN)}, got {class_name!r}")
    cls = catalog.get_class(class_name)
    comps, labels = [], []
    for mesh, part in FOREIGN[class_name](rng):
        mesh, ids = shapes.labelled_component(mesh, part, cls.parts, f"foreign {class_name}")
        comps.append(mesh)
        labels.append(ids)
    mesh, face_part = shapes.union(comps, labels)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return shapes.PartMesh(mesh, face_part, cls.parts, class_name)
