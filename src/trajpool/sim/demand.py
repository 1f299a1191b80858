"""Fleet and Poisson demand → a SUMO route file (vTypes, routes, vehicles sorted by depart time).

Arrivals are Poisson per stream (mainline, on-ramp): exponential gaps with rate flow × scale, drawn
from ``numpy.random.default_rng(seed)``; each vehicle's type is drawn from the fleet shares and its
route from the exit shares, so the same seed gives the same file byte for byte.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np

from trajpool.sim.scenes import Scene, VehicleType

# attributes that only the sub-lane model knows
SUBLANE_ONLY = ("lcSigma",)


def fleet_types(scene: Scene) -> list[VehicleType]:
    """The scene's fleet, plus HOV twins of the cars where the scene has an HOV lane."""
    fleet = list(scene.fleet)
    if scene.hov_lane is None or scene.hov_share <= 0:
        return fleet
    out: list[VehicleType] = []
    for t in fleet:
        if t.sumo_class == "passenger":
            out.append(replace(t, share=t.share * (1 - scene.hov_share)))
            out.append(replace(t, name=f"{t.name}_hov", share=t.share * scene.hov_share, sumo_class="hov"))
        else:
            out.append(t)
    return out


def vtype_element(t: VehicleType, sublane: bool) -> ET.Element:
    attrib = {"id": t.name, "vClass": t.sumo_class, "length": f"{t.length:g}", "width": f"{t.width:g}",
              "accel": f"{t.accel:g}", "decel": f"{t.decel:g}", "emergencyDecel": "9", "tau": f"{t.tau:g}",
              "sigma": f"{t.sigma:g}", "maxSpeed": f"{t.max_speed:g}", "speedFactor": t.speed_factor,
              "minGap": f"{t.min_gap:g}", "carFollowModel": "Krauss"}
    if sublane:
        attrib["maxSpeedLat"] = f"{t.max_speed_lat:g}"
        attrib["latAlignment"] = "center"
    for key, value in t.lc:
        if sublane or key not in SUBLANE_ONLY:
            attrib[key] = value
    return ET.Element("vType", attrib)


def poisson_times(rng: np.random.Generator, rate: float, duration: float) -> np.ndarray:
    """Arrival times (s) of a Poisson process of ``rate`` (1/s) on [0, duration)."""
    if rate <= 0:
        return np.zeros(0)
    n = int(rate * duration + 10 * np.sqrt(rate * duration) + 20)
    times = np.cumsum(rng.exponential(1.0 / rate, size=n))
    while times[-1] < duration:  # practically never: the draw above covers 10 σ
        times = np.concatenate([times, times[-1] + np.cumsum(rng.exponential(1.0 / rate, size=n))])
    return times[times < duration]


def write_routes(scene: Scene, routes: dict[str, tuple[str, ...]], path: Path, *, duration: float,
                 seed: int, demand_scale: float, sublane: bool) -> int:
    """Write the route file for ``duration`` s of demand; return the number of vehicles."""
    rng = np.random.default_rng(seed)
    types = fleet_types(scene)
    shares = np.array([t.share for t in types])
    shares = shares / shares.sum()
    streams = [("main", scene.mainline_flow, scene.exit_share_mainline),
               ("ramp", scene.ramp_flow, scene.exit_share_ramp)]
    departs, route_ids, type_ids = [], [], []
    for name, flow, exit_share in streams:
        times = poisson_times(rng, flow * demand_scale / 3600.0, duration)
        exits = rng.random(len(times)) < exit_share if f"{name}_exit" in routes else np.zeros(len(times), bool)
        departs.append(times)
        route_ids.append(np.where(exits, f"{name}_exit", name))
        type_ids.append(rng.choice(len(types), size=len(times), p=shares))
    depart = np.round(np.concatenate(departs), 1)  # on the 0.1 s step grid
    route = np.concatenate(route_ids)
    vtype = np.concatenate(type_ids)
    order = np.lexsort((route, depart))  # stable, seed-determined order
    root = ET.Element("routes")
    for t in types:
        root.append(vtype_element(t, sublane))
    for rid, edges in routes.items():
        ET.SubElement(root, "route", id=rid, edges=" ".join(edges))
    for vid, i in enumerate(order, start=1):
        ET.SubElement(root, "vehicle", id=str(vid), type=types[vtype[i]].name, route=str(route[i]),
                      depart=f"{depart[i]:.1f}", departLane="best", departSpeed="max")
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return len(order)
