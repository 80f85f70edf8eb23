"""A self-contained interactive HTML viewer of Panda problems and plans (no network, no
libraries): drag to turn the scene, the slider (or "play") moves the arm along the plan;
a timed plan (``cdmp plan --timed``) plays at its real speed.

The page holds, per problem, the obstacles as wire edges, the arm's skeleton at every state
of each plan and the gripper's path, all as JSON, and a small canvas renderer.
"""

from __future__ import annotations

import json

import numpy as np

from cdmp.evaluation.figures import UNTIMED_FRAME_S, plan_timeline
from cdmp.geometry.shapes3d import quat_to_matrix
from cdmp.types import Cuboid, Cylinder, Sphere


def _edges(o) -> list[list[list[float]]]:
    """Wire polylines of one obstacle (world frame)."""
    if isinstance(o, Cuboid):
        h = np.asarray(o.size) / 2
        c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        c = c @ quat_to_matrix(o.quaternion).T + o.center
        pairs = [
            (0, 1),
            (2, 3),
            (4, 5),
            (6, 7),
            (0, 2),
            (1, 3),
            (4, 6),
            (5, 7),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ]
        return [[c[a].tolist(), c[b].tolist()] for a, b in pairs]
    u = np.linspace(0, 2 * np.pi, 25)
    if isinstance(o, Cylinder):
        r = quat_to_matrix(o.quaternion)
        out = []
        for z in (-o.height / 2, o.height / 2):
            ring = np.c_[o.radius * np.cos(u), o.radius * np.sin(u), np.full_like(u, z)]
            out.append((ring @ r.T + o.center).tolist())
        for a in u[:-1:6]:
            seg = np.array(
                [[o.radius * np.cos(a), o.radius * np.sin(a), s * o.height / 2] for s in (-1, 1)]
            )
            out.append((seg @ r.T + o.center).tolist())
        return out
    if isinstance(o, Sphere):
        z = np.zeros_like(u)
        rings = [
            np.c_[np.cos(u), np.sin(u), z],
            np.c_[np.cos(u), z, np.sin(u)],
            np.c_[z, np.cos(u), np.sin(u)],
        ]
        return [(o.radius * g + o.center).tolist() for g in rings]
    return []


def _densify(traj: np.ndarray, step: float = 0.05) -> np.ndarray:
    """Insert states so that no joint moves more than ``step`` rad between two (display)."""
    out = [traj[:1]]
    for a, b in zip(traj[:-1], traj[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        out.append(a + (b - a) * np.linspace(0, 1, n + 1)[1:, None])
    return np.concatenate(out)


FRAME_S = 1 / 30  # a timed plan is drawn at most 30 times a second


def _frames(r) -> tuple[np.ndarray, np.ndarray]:
    """The states a plan is drawn at and their times ``((F, D), (F,))``: its timeline
    (:func:`~cdmp.evaluation.figures.plan_timeline`), a timed one thinned to
    :data:`FRAME_S` with the last sample kept."""
    q, t = plan_timeline(r, _densify)
    if r.timed is None:
        return q, t
    keep = [0]
    for k in range(1, len(t)):
        if t[k] - t[keep[-1]] >= FRAME_S - 1e-9:
            keep.append(k)
    if keep[-1] != len(t) - 1:
        keep.append(len(t) - 1)
    return q[keep], t[keep]


def write_viewer(ps, out, plans: dict | None = None, max_problems: int = 16) -> None:
    from cdmp.io import atomic_write_text
    from cdmp.robots.panda.ik import arm_skeleton, grasp_pose

    scenes = []
    for p in ps.problems[:max_problems]:
        paths = {}
        for name, pl in (plans or {}).items():
            r = pl.get(p.id)
            if r is not None and r.trajectory is not None:
                t, times = _frames(r)
                paths[name] = {
                    "arm": [np.round(arm_skeleton(q), 4).tolist() for q in t],
                    "ee": np.round(grasp_pose(t)[:, :3, 3], 4).tolist(),
                    "t": np.round(times, 4).tolist(),
                    "timed": r.timed is not None,
                }
        if not paths:
            t = np.stack([p.start, p.goal])
            paths["start / goal"] = {
                "arm": [np.round(arm_skeleton(q), 4).tolist() for q in t],
                "ee": [],
                "t": [0.0, UNTIMED_FRAME_S],
                "timed": False,
            }
        wires = [
            e
            for o in p.obstacles
            if not (isinstance(o, Cuboid) and o.size[0] > 2.5)
            for e in _edges(o)
        ]
        wires = [[[round(v, 4) for v in pt] for pt in w] for w in wires]
        scenes.append({"id": p.id, "wires": wires, "paths": paths})
    atomic_write_text(out, _PAGE.replace("__DATA__", script_json(scenes)))


def script_json(obj) -> str:
    """JSON safe inside a ``<script>`` block: ``<``, ``>`` and ``&`` (and the two line
    separators JavaScript rejects) written as escapes, so a problem id holding
    ``</script>`` stays a string."""
    text = json.dumps(obj)
    for ch, esc in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"),
                    ("\u2028", "\\u2028"), ("\u2029", "\\u2029")):  # fmt: skip
        text = text.replace(ch, esc)
    return text


_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>cdmp: Panda plans</title>
<style>body{font:13px sans-serif;margin:8px}canvas{border:1px solid #ccc;cursor:grab}
.row{margin:4px 0}</style></head><body>
<div class="row"><select id="prob"></select> <select id="plan"></select>
<button id="play">play</button> state <input id="t" type="range" min="0" value="0"> <span id="tl"></span></div>
<canvas id="c" width="900" height="650"></canvas>
<div class="row">drag: turn; wheel: zoom. Grey: obstacles; blue: the arm; orange: the gripper's path.</div>
<script>
const S=__DATA__;let yaw=-0.9,pitch=0.45,zoom=380,cur=0,timer=null;// timer: when playback's time 0 was
const c=document.getElementById('c'),g=c.getContext('2d'),P=document.getElementById('prob'),
L=document.getElementById('plan'),T=document.getElementById('t'),TL=document.getElementById('tl');
S.forEach((s,i)=>P.add(new Option(s.id,i)));
function plans(){L.innerHTML='';Object.keys(S[cur].paths).forEach(k=>L.add(new Option(k,k)));sync()}
function path(){return S[cur].paths[L.value]}
function sync(){T.max=path().arm.length-1;if(+T.value>+T.max)T.value=0;draw()}
function at(sec){const t=path().t;let k=0;while(k+1<t.length&&t[k+1]<=sec)k++;return k}
function pr(p){const x=p[0]-0.35,y=p[1],z=p[2]-0.35;const cy=Math.cos(yaw),sy=Math.sin(yaw),
cp=Math.cos(pitch),sp=Math.sin(pitch);const X=cy*x-sy*y,Y=sy*x+cy*y;const Z=cp*z-sp*Y;
return[c.width/2+zoom*X,c.height/2-zoom*Z]}
function line(pts,col,w){g.strokeStyle=col;g.lineWidth=w;g.beginPath();pts.forEach((p,i)=>{const q=pr(p);
i?g.lineTo(q[0],q[1]):g.moveTo(q[0],q[1])});g.stroke()}
function draw(){g.clearRect(0,0,c.width,c.height);const s=S[cur];line([[-0.3,0,0],[0.3,0,0]],'#e88',1);
line([[0,-0.3,0],[0,0.3,0]],'#8b8',1);line([[0,0,0],[0,0,0.3]],'#88e',1);
s.wires.forEach(w=>line(w,'#999',1));const p=path();if(p.ee.length)line(p.ee,'#f80',2);
const k=+T.value;line(p.arm[k],'#1565c0',4);
TL.textContent=p.t[k].toFixed(2)+' / '+p.t[p.t.length-1].toFixed(2)+' s'+(p.timed?'':' (untimed: 60 ms a state)')}
let drag=null;c.onmousedown=e=>drag=[e.clientX,e.clientY,yaw,pitch];onmouseup=()=>drag=null;
onmousemove=e=>{if(!drag)return;yaw=drag[2]-(e.clientX-drag[0])/200;
pitch=Math.max(-1.5,Math.min(1.5,drag[3]+(e.clientY-drag[1])/200));draw()};
c.onwheel=e=>{e.preventDefault();zoom*=e.deltaY<0?1.1:0.9;draw()};
P.onchange=()=>{cur=+P.value;plans()};L.onchange=sync;T.oninput=draw;
function tick(now){if(!timer)return;const t=path().t,end=t[t.length-1]+0.5;
T.value=at(((now-timer)/1000)%end);draw();requestAnimationFrame(tick)}
document.getElementById('play').onclick=()=>{if(timer){timer=null;return}
timer=performance.now()-1000*path().t[+T.value];requestAnimationFrame(tick)};plans();
</script></body></html>
"""
