"""Scene → plain-XML network (nodes, edges, explicit lane connections) → ``netconvert``.

Axes: SUMO's x is the study area's y shifted by the approach length (so the network starts at 0);
SUMO's y is minus the lateral x (SUMO's y grows to the left, NGSIM's Local_X to the right). Each edge
is a straight segment whose shape is the centre line of its lanes (``spreadType="center"``), so a
lane keeps the same lateral position from one edge to the next, and SUMO lane index 0 (the
rightmost lane) is the edge's highest NGSIM lane number.
"""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from trajpool.sim.scenes import Scene

RAMP_APPROACH = 200.0  # m of on-ramp before the study area (unrecorded)
OFFRAMP_TAIL = 200.0  # m of off-ramp after the study area (unrecorded)
OFFRAMP_DIVERGE = 8.0  # m the off-ramp moves right over its recorded length
EXIT_LENGTH = 200.0  # m after the bottleneck


@dataclass(frozen=True)
class Edge:
    """One straight edge: study-area y range (m), NGSIM lanes left → right, speed (m/s)."""

    id: str
    y0: float
    y1: float
    lanes: tuple[int, ...]
    speed: float
    study: bool
    shift_end: float = 0.0  # m the end of the edge is moved to the right (off-ramp divergence)
    allow_first: str | None = None  # SUMO vClasses allowed on the leftmost lane (HOV), None = all
    at_lane: int | None = None  # lateral position of this NGSIM lane (off-ramp: where the aux lane was)


@dataclass(frozen=True)
class Network:
    """What the simulator and the FCD converter need to know about a built network."""

    net_file: Path
    lane_map: dict[str, int]  # SUMO lane id (normal and internal) → NGSIM lane
    study_edges: tuple[str, ...]  # SUMO edge ids (normal and internal) inside the study area
    origin_x: float  # SUMO x of study y = 0
    routes: dict[str, tuple[str, ...]]  # route name → edge ids


def scene_edges(scene: Scene) -> tuple[list[Edge], list[tuple[str, str, dict[int, int]]], dict[str, tuple[str, ...]]]:
    """Edges, connections ((from, to, {from NGSIM lane: to NGSIM lane})) and routes of a scene."""
    m = scene.mainline_lanes
    main = tuple(range(1, m + 1))
    aux = (scene.aux_lane,) if scene.aux_lane else ()
    hov = "hov motorcycle" if scene.hov_lane == 1 else None
    L = scene.study_length
    R = scene.ramp_lane_length
    ident = lambda lanes: {k: k for k in lanes}  # noqa: E731
    edges = [
        Edge("up", -scene.upstream_length, 0.0, main, scene.speed, False, allow_first=hov),
        Edge("ramp_up", -RAMP_APPROACH, 0.0, (scene.ramp_lane,), scene.ramp_speed, False),
        Edge("s1", 0.0, R, main + aux + (scene.ramp_lane,), scene.speed, True, allow_first=hov),
    ]
    conns = [("up", "s1", ident(main)), ("ramp_up", "s1", ident((scene.ramp_lane,)))]
    end_main = "s2"
    if scene.aux_lane:
        if scene.aux_end is None or scene.offramp_lane is None:
            raise ValueError(f"scene {scene.name!r}: an auxiliary lane needs aux_end and offramp_lane")
        A = float(scene.aux_end)
        edges += [Edge("s2", R, A, main + aux, scene.speed, True, allow_first=hov),
                  Edge("s3", A, L, main, scene.speed, True, allow_first=hov),
                  Edge("off", A, L, (scene.offramp_lane,), scene.ramp_speed, True, shift_end=OFFRAMP_DIVERGE,
                       at_lane=scene.aux_lane),
                  Edge("off_down", L, L + OFFRAMP_TAIL, (scene.offramp_lane,), scene.ramp_speed, False,
                       at_lane=scene.aux_lane)]
        conns += [("s1", "s2", ident(main + aux)), ("s2", "s3", ident(main)),
                  ("s2", "off", {scene.aux_lane: scene.offramp_lane}),
                  ("off", "off_down", ident((scene.offramp_lane,)))]
        end_main = "s3"
    else:
        edges.append(Edge("s2", R, L, main, scene.speed, True, allow_first=hov))
        conns.append(("s1", "s2", ident(main)))
    G, B = scene.gap_length, scene.bottleneck_length
    neck = tuple(range(1, (scene.bottleneck_lanes or m) + 1))
    edges += [Edge("gap", L, L + G, main, scene.speed, False, allow_first=hov),
              Edge("neck", L + G, L + G + B, neck, scene.bottleneck_speed, False),
              Edge("exit", L + G + B, L + G + B + EXIT_LENGTH, neck, scene.speed, False)]
    conns += [(end_main, "gap", ident(main)), ("gap", "neck", ident(neck)), ("neck", "exit", ident(neck))]
    through = ("up", "s1", "s2") + (("s3",) if scene.aux_lane else ()) + ("gap", "neck", "exit")
    ramp_through = ("ramp_up",) + through[1:]
    routes = {"main": through, "ramp": ramp_through}
    if scene.aux_lane:
        routes["main_exit"] = ("up", "s1", "s2", "off", "off_down")
        routes["ramp_exit"] = ("ramp_up", "s1", "s2", "off", "off_down")
    return edges, conns, routes


def _centre_x(lanes: tuple[int, ...], width: float) -> float:
    """Lateral (NGSIM-style, m) centre of a run of lanes."""
    return (min(lanes) - 1 + max(lanes)) * width / 2.0


def write_plain_xml(scene: Scene, folder: Path) -> tuple[Path, Path, Path, dict[str, tuple[str, ...]], list[Edge]]:
    """Write ``.nod.xml``, ``.edg.xml``, ``.con.xml`` for ``scene`` into ``folder``."""
    edges, conns, routes = scene_edges(scene)
    W, x0 = scene.lane_width, scene.upstream_length
    nodes: dict[str, tuple[float, float]] = {}

    def node_for(y: float, tag: str) -> str:
        name = f"n{tag}{int(round(y * 10))}"
        nodes.setdefault(name, (y + x0, 0.0))
        return name

    nod, edg = ET.Element("nodes"), ET.Element("edges")
    for e in edges:
        # the ramp's first node and the node between the two off-ramp edges are their own
        start = node_for(e.y0, "r" if e.id == "ramp_up" else ("o" if e.id == "off_down" else ""))
        end = node_for(e.y1, "o" if e.id == "off" else "")
        cx = _centre_x((e.at_lane,) if e.at_lane else e.lanes, W)
        shift0 = OFFRAMP_DIVERGE if e.id == "off_down" else 0.0
        shape = f"{e.y0 + x0:.2f},{-(cx + shift0):.2f} {e.y1 + x0:.2f},{-(cx + shift0 + e.shift_end):.2f}"
        el = ET.SubElement(edg, "edge", id=e.id, attrib={"from": start, "to": end},
                           numLanes=str(len(e.lanes)), speed=f"{e.speed:.3f}", priority="10",
                           spreadType="center", shape=shape, width=f"{W:.2f}")
        if e.allow_first is not None:
            ET.SubElement(el, "lane", index=str(len(e.lanes) - 1), allow=e.allow_first)
    for name, (x, y) in sorted(nodes.items()):
        ET.SubElement(nod, "node", id=name, x=f"{x:.2f}", y=f"{y:.2f}", type="priority")
    con = ET.Element("connections")
    by_id = {e.id: e for e in edges}
    for frm, to, lane_pairs in conns:
        fe, te = by_id[frm], by_id[to]
        for a, b in sorted(lane_pairs.items()):
            ET.SubElement(con, "connection", attrib={"from": frm, "to": to,
                                                     "fromLane": str(sumo_index(fe.lanes, a)),
                                                     "toLane": str(sumo_index(te.lanes, b))})
    paths = []
    for root, suffix in ((nod, "nod"), (edg, "edg"), (con, "con")):
        ET.indent(root)
        path = folder / f"{scene.name}.{suffix}.xml"
        ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
        paths.append(path)
    return paths[0], paths[1], paths[2], routes, edges


def sumo_index(lanes: tuple[int, ...], ngsim_lane: int) -> int:
    """SUMO lane index (0 = rightmost) of NGSIM lane ``ngsim_lane`` on an edge with ``lanes`` (left → right)."""
    return len(lanes) - 1 - lanes.index(ngsim_lane)


def build_network(scene: Scene, folder: Path, netconvert: str) -> Network:
    """Write the plain XML and run ``netconvert``; return the net and its lane/edge maps."""
    folder.mkdir(parents=True, exist_ok=True)
    nod, edg, con, routes, edges = write_plain_xml(scene, folder)
    net = folder / f"{scene.name}.net.xml"
    cmd = [netconvert, "--node-files", str(nod), "--edge-files", str(edg), "--connection-files", str(con),
           "--output-file", str(net), "--no-turnarounds", "true", "--offset.disable-normalization", "true",
           "--junctions.corner-detail", "0", "--rectangular-lane-cut", "true", "--no-warnings", "true",
           "--aggregate-warnings", "0"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"netconvert failed: {result.stderr.strip()}")
    lane_map, study = lane_tables(net, edges)
    return Network(net, lane_map, study, scene.upstream_length, routes)


def lane_tables(net_file: Path, edges: list[Edge]) -> tuple[dict[str, int], tuple[str, ...]]:
    """Map every SUMO lane (internal ones by their connection's from-lane) to its NGSIM lane."""
    by_id = {e.id: e for e in edges}
    lane_map: dict[str, int] = {}
    for e in edges:
        for k in e.lanes:
            lane_map[f"{e.id}_{sumo_index(e.lanes, k)}"] = k
    study = {e.id for e in edges if e.study}
    root = ET.parse(net_file).getroot()
    for c in root.iter("connection"):
        via = c.get("via")
        frm = c.get("from", "")
        if via is None or frm not in by_id:
            continue
        ngsim = lane_map[f"{frm}_{c.get('fromLane')}"]
        lane_map[via] = ngsim
        internal_edge = via.rsplit("_", 1)[0]
        if frm in study and c.get("to") in study:
            study.add(internal_edge)
    return lane_map, tuple(sorted(study))
