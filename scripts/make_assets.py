"""Generate the rover's visual meshes, their mesh-derived inertials and the rover/scene MJCF files.

Run from the repository root: ``python scripts/make_assets.py``. Writes ``assets/rover/assets/*.stl``,
``assets/rover/assets/inertials.json``, ``assets/rover/rover.xml`` (roller wheels) and
``assets/rover/rover_fast.xml`` (capsule wheels) and the scenes ``scene.xml``/``scene_fast.xml``.
Masses come from ``RoverDesign``; each part's inertia is that of its mesh at uniform density.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from twin.world.rover_model import (
    ASSET_DIR,
    DEFAULT_NUM_ROLLERS,
    ROLLER_COUNTS,
    RoverDesign,
    roller_length_m,
    rover_xml,
    scene_xml,
)

LIDAR_BASE_M = (0.05, 0.05, 0.045)  # Hokuyo UST-20LX: 50 x 50 x 70 mm overall
LIDAR_HEAD_M = (0.021, 0.025)  # radius, height of the optical window; the scan plane is its centre


def _z_to(axis: np.ndarray) -> np.ndarray:
    """4x4 rotation taking +z to `axis`."""
    return trimesh.geometry.align_vectors([0.0, 0.0, 1.0], np.asarray(axis, dtype=float) / np.linalg.norm(axis))


def chassis_meshes(design: RoverDesign) -> dict[str, trimesh.Trimesh]:
    """Chassis, mast and LiDAR meshes in the chassis body frame (origin at axle height)."""
    cx, cy, cz = design.chassis_size_m
    zc = design.chassis_centre_z_m
    move = trimesh.transformations.translation_matrix
    body = trimesh.creation.box(extents=(cx, cy, cz), transform=move((0, 0, zc)))
    deck = trimesh.creation.box(extents=(cx * 0.8, cy * 0.8, 0.01), transform=move((0, 0, zc + cz / 2 + 0.005)))
    chassis = trimesh.util.concatenate([body, deck])
    top = zc + cz / 2 + 0.01
    scan_z = design.lidar_site_z_m
    head_r, head_h = LIDAR_HEAD_M
    base_top = scan_z - head_h / 2
    base_bottom = base_top - LIDAR_BASE_M[2]
    mast = trimesh.creation.cylinder(
        radius=design.mast_radius_m, height=base_bottom - top, sections=24,
        transform=trimesh.transformations.translation_matrix((0, 0, (top + base_bottom) / 2)),
    )
    lidar = trimesh.util.concatenate([
        trimesh.creation.box(
            extents=LIDAR_BASE_M,
            transform=trimesh.transformations.translation_matrix((0, 0, (base_top + base_bottom) / 2)),
        ),
        trimesh.creation.cylinder(
            radius=head_r, height=head_h, sections=32,
            transform=trimesh.transformations.translation_matrix((0, 0, scan_z)),
        ),
    ])
    return {"chassis": chassis, "mast": mast, "lidar": lidar}


def hub_mesh(design: RoverDesign) -> trimesh.Trimesh:
    """Wheel hub (side plates and axle boss), axis along y, in the wheel body frame."""
    rot = trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0))
    return trimesh.creation.cylinder(
        radius=design.hub_radius_m, height=design.wheel_width_m, sections=32, transform=rot
    )


def roller_mesh(design: RoverDesign, num_rollers: int) -> trimesh.Trimesh:
    """Barrel-shaped roller along its local z axis, centred at the origin."""
    length = roller_length_m(design, num_rollers)
    r_mid = design.roller_sphere_radius_m
    z = np.linspace(-length / 2, length / 2, 9)
    radius = r_mid * (1.0 - 0.4 * (2.0 * z / length) ** 2)
    profile = np.concatenate([[[0.0, z[0]]], np.stack([radius, z], axis=1), [[0.0, z[-1]]]])
    mesh = trimesh.creation.revolve(profile, sections=20)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def ring_mesh(design: RoverDesign, num_rollers: int, sign: float) -> trimesh.Trimesh:
    """All rollers of one wheel in the wheel frame (the fast model's static visual)."""
    d = design.roller_centre_distance_m
    base = roller_mesh(design, num_rollers)
    rollers = []
    for k in range(num_rollers):
        phi = 2.0 * math.pi * k / num_rollers
        tf = _z_to((math.cos(phi), sign, math.sin(phi)))
        tf[:3, 3] = (d * math.sin(phi), 0.0, -d * math.cos(phi))
        rollers.append(base.copy().apply_transform(tf))
    return trimesh.util.concatenate(rollers)


def _mass_properties(mesh: trimesh.Trimesh, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia tensor about it for `mesh` at the uniform density giving `mass`."""
    if not mesh.is_watertight:
        raise ValueError("inertia needs a watertight mesh")
    density = mass / mesh.volume
    return np.array(mesh.center_mass), np.array(mesh.moment_inertia) * density


def combine(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Total mass, centre of mass and inertia about it of (mass, com, inertia-about-own-com) parts."""
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in parts:
        d = c - com
        inertia += i + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


def _entry(mass: float, com: np.ndarray, inertia: np.ndarray) -> dict:
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    return {"mass": float(mass), "pos": [float(v) for v in com], "fullinertia": [float(v) for v in full]}


def build(design: RoverDesign, asset_dir: Path) -> dict:
    mesh_dir = asset_dir / "assets"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    inertials: dict = {}

    parts = chassis_meshes(design)
    masses = {"chassis": design.chassis_mass_kg, "mast": design.mast_mass_kg, "lidar": design.lidar_mass_kg}
    props = []
    for name, mesh in parts.items():
        mesh.export(mesh_dir / f"{name}.stl")
        com, inertia = _mass_properties(mesh, masses[name])
        props.append((masses[name], com, inertia))
    inertials["chassis"] = _entry(*combine(props))

    hub = hub_mesh(design)
    hub.export(mesh_dir / "wheel_hub.stl")
    hub_com, hub_inertia = _mass_properties(hub, design.hub_mass_kg)
    inertials["wheel_hub"] = _entry(design.hub_mass_kg, hub_com, hub_inertia)

    for n in ROLLER_COUNTS:
        mesh = roller_mesh(design, n)
        mesh.export(mesh_dir / f"roller_{n}.stl")
        com, inertia = _mass_properties(mesh, design.rollers_mass_kg / n)
        inertials[f"roller_{n}"] = _entry(design.rollers_mass_kg / n, com, inertia)

    for tag, sign in (("p", 1.0), ("m", -1.0)):
        ring_mesh(design, DEFAULT_NUM_ROLLERS, sign).export(mesh_dir / f"rollers_ring_{tag}.stl")
    ring = ring_mesh(design, DEFAULT_NUM_ROLLERS, 1.0)
    ring_com, ring_inertia = _mass_properties(ring, design.rollers_mass_kg)
    mass, _, wheel_inertia = combine(
        [(design.hub_mass_kg, hub_com, hub_inertia), (design.rollers_mass_kg, ring_com, ring_inertia)]
    )
    i_spin = wheel_inertia[1, 1]
    i_perp = 0.5 * (wheel_inertia[0, 0] + wheel_inertia[2, 2])
    # The fast wheel spins sqrt(2) times slower than the mecanum wheel it stands for: twice the
    # spin inertia keeps its kinetic energy; the second half goes into the joint's armature
    # because a body's inertia must satisfy the triangle inequality.
    inertials["fast_wheel"] = {
        "mass": float(mass), "diaginertia": [float(i_perp), float(i_perp), float(i_spin)],
        "extra_armature": float(i_spin),
    }

    (mesh_dir / "inertials.json").write_text(json.dumps(inertials, indent=2) + "\n")
    (asset_dir / "rover.xml").write_text(rover_xml("rollers", DEFAULT_NUM_ROLLERS, design, inertials))
    (asset_dir / "rover_fast.xml").write_text(rover_xml("fast", DEFAULT_NUM_ROLLERS, design, inertials))
    (asset_dir / "scene.xml").write_text(scene_xml("rollers", DEFAULT_NUM_ROLLERS, design))
    (asset_dir / "scene_fast.xml").write_text(scene_xml("fast", DEFAULT_NUM_ROLLERS, design))
    return inertials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--asset-dir", type=Path, default=ASSET_DIR, help="output folder (default assets/rover)")
    args = parser.parse_args()
    inertials = build(RoverDesign(), args.asset_dir)
    total = inertials["chassis"]["mass"] + 4 * (inertials["wheel_hub"]["mass"] + RoverDesign().rollers_mass_kg)
    print(f"wrote {args.asset_dir}: total mass {total:.3f} kg")


if __name__ == "__main__":
    main()
