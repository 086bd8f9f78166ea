"""Episode viewer: one self-contained HTML page (and a static summary figure) from an episode record.

``render_html(record)`` returns a page with the record embedded and plain JavaScript / SVG only:
no library, no font, no request of any kind, so it works offline and from a file. It draws the
network (the 9 subnets as boxes with their hosts and router, the router links, blocked subnet
pairs as dashed red lines) and a timeline (play / pause / step / slider) over the episode's
steps. At each step, every host shows the *true* red presence (filled: unprivileged, dark:
privileged -- what blue does not see, marked as such), the events blue saw (orange dot), its known
decoys (blue square), OTService stopped (black ring) and the blue action on it (solid ring:
executed this step, dashed: in progress). A side panel lists each blue agent's action and the
step's reward by type; strips under the network show the cumulative team reward, the reward by
type and the compromised / escalated host counts, with the current step marked (click to jump).

``summary_figure(record, path)`` writes the same episode as a static matplotlib figure.
"""
from __future__ import annotations

import json

import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.evaluation.episode import REWARD_TYPES, check_record

# Subnet boxes (x, y) on a 1180 x 480 canvas: the internet on top, the zones below it.
BOX_W, BOX_H = 220, 130
LAYOUT = {C.INET: (480, 10), C.RZA: (20, 175), C.RZB: (255, 175), C.CN: (490, 175), C.PAZ: (820, 175),
          C.OZA: (20, 335), C.OZB: (255, 335), C.ADM: (705, 335), C.OFF: (940, 335)}

_PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>__TITLE__</title>
<style>
body{font-family:sans-serif;margin:10px;color:#222;font-size:13px}
#top{display:flex;gap:12px}
#panel{width:330px;font-size:12px}
#panel table{border-collapse:collapse;width:100%}
#panel td{border-bottom:1px solid #eee;padding:2px 4px;vertical-align:top}
.box{fill:#f6f8fa;stroke:#8a96a3}
.blue{fill:#e8f0ff}
.label{font-size:11px;fill:#333}
.note{color:#a00}
#controls{margin:6px 0}
#controls button{width:70px}
svg text{pointer-events:none}
</style></head><body>
<h3 id="title">__TITLE__</h3>
<div id="controls">
<button id="play">play</button> <button id="prev">&lt; step</button> <button id="next">step &gt;</button>
<input id="slider" type="range" min="0" max="0" value="0" style="width:600px">
<span id="stepnum"></span> speed <select id="speed"><option value="400">slow</option>
<option value="120" selected>normal</option><option value="30">fast</option></select>
</div>
<div id="top">
<svg id="net" width="1180" height="480" viewBox="0 0 1180 480"></svg>
<div id="panel"></div>
</div>
<svg id="strips" width="1180" height="300" viewBox="0 0 1180 300"></svg>
<p>Hosts: light red = an unprivileged red session, dark red = a privileged one; orange dot = an event blue saw
this step; blue square = a decoy blue deployed; blue ring = blue's action executed this step (dashed: in
progress); black ring = OTService stopped. Grey lines: router links; dashed red: a blocked subnet pair.
Blue-shaded boxes are the defended subnets; the strips are clickable.</p>
<p class="note">Red fill = the simulator's true state (which hosts hold red sessions): the blue agents never
see it. They see the orange event dots, their own decoys, blocks and actions.</p>
<script>
const REC = __DATA__;
const LAYOUT = __LAYOUT__, BW = __BW__, BH = __BH__;
const NS = "http://www.w3.org/2000/svg";
const T = REC.T;
let step = 0, timer = null;
function el(tag, attrs, parent, text) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}
const net = document.getElementById("net"), strips = document.getElementById("strips");
const blueSubnets = new Set(REC.agents.flat());
const pos = {}, hostEls = {};
// subnet boxes and hosts
const bySubnet = {};
for (const h of REC.hosts) (bySubnet[h.subnet] = bySubnet[h.subnet] || []).push(h);
const linkLayer = el("g", {}, net), blockLayer = el("g", {id: "blocks"}, net);
for (const s in LAYOUT) {
  const [x, y] = LAYOUT[s];
  el("rect", {x: x, y: y, width: BW, height: BH, rx: 8, class: "box" + (blueSubnets.has(+s) ? " blue" : "")}, net);
  el("text", {x: x + 6, y: y + 14, class: "label"}, net, REC.subnets[s].replace("_subnet", ""));
  const hosts = bySubnet[s] || [];
  let ns = 0, nu = 0;
  for (const h of hosts) {
    let cx, cy;
    if (h.kind === "router") { cx = x + BW - 16; cy = y + 12; pos["r" + s] = [cx, cy]; }
    else if (h.kind === "internet") { cx = x + 30; cy = y + 60; }
    else if (h.kind === "server") { cx = x + 20 + 24 * ns++; cy = y + 42; }
    else { cx = x + 20 + 22 * (nu % 9); cy = y + 74 + 26 * Math.floor(nu / 9); nu++; }
    const g = el("g", {}, net);
    const shape = h.kind === "router" ? el("rect", {x: cx - 7, y: cy - 7, width: 14, height: 14, fill: "#c9d1d9", stroke: "#555"}, g)
                                      : el("circle", {cx: cx, cy: cy, r: 8, fill: "#dfe7ef", stroke: "#555"}, g);
    el("title", {}, shape, h.name);
    const ring = el("circle", {cx: cx, cy: cy, r: 11, fill: "none", stroke: "none", "stroke-width": 2.5}, g);
    const ev = el("circle", {cx: cx - 7, cy: cy - 7, r: 3, fill: "orange", visibility: "hidden"}, g);
    const dec = el("rect", {x: cx + 5, y: cy - 10, width: 5, height: 5, fill: "#1f6feb", visibility: "hidden"}, g);
    const imp = el("circle", {cx: cx, cy: cy, r: 5, fill: "none", stroke: "black", "stroke-width": 2, visibility: "hidden"}, g);
    hostEls[h.slot] = {shape: shape, ring: ring, ev: ev, dec: dec, imp: imp, kind: h.kind};
    pos[h.slot] = [cx, cy];
  }
}
const centre = s => [LAYOUT[s][0] + BW / 2, LAYOUT[s][1] + BH / 2];
for (const [a, b] of REC.subnet_links) {
  const p = pos["r" + a] || centre(a), q = pos["r" + b] || centre(b);
  el("line", {x1: p[0], y1: p[1], x2: q[0], y2: q[1], stroke: "#9aa5b1", "stroke-width": 1.5}, linkLayer);
}
// strips
const STRIPS = [["cumulative team reward", [cum(REC.reward.team)], ["#222"]],
  ["cumulative reward by type (LWF, ASF, RIA, restore cost)", __TYPES__.map((_, k) => cum(REC.reward.by_type.map(r => r[k].reduce((a, b) => a + b, 0)))).concat([cum(REC.reward.restore_cost)]), ["#d29922", "#8250df", "#cf222e", "#57606a"]],
  ["hosts holding red: any (true state), privileged", [REC.truth.red_user.map((u, t) => new Set(u.concat(REC.truth.red_root[t])).size), REC.truth.red_root.map(r => r.length)], ["#ff6b6b", "#8b0000"]]];
function cum(xs) { let s = 0; return xs.map(x => (s += x)); }
const SX = t => 60 + 1100 * t / Math.max(T - 1, 1);
const markers = [];
STRIPS.forEach(([name, series, colours], i) => {
  const y0 = 10 + i * 98, h = 80;
  const all = series.flat(), lo = Math.min(0, ...all), hi = Math.max(0, ...all) || 1;
  const SY = v => y0 + h - h * (v - lo) / ((hi - lo) || 1);
  el("rect", {x: 60, y: y0, width: 1100, height: h, fill: "#fafbfc", stroke: "#ddd"}, strips);
  el("text", {x: 64, y: y0 + 12, class: "label"}, strips, name);
  el("text", {x: 2, y: y0 + 10, class: "label"}, strips, hi.toFixed(0));
  el("text", {x: 2, y: y0 + h, class: "label"}, strips, lo.toFixed(0));
  series.forEach((ys, j) => el("polyline", {points: ys.map((v, t) => SX(t) + "," + SY(v)).join(" "), fill: "none",
                                            stroke: colours[j], "stroke-width": 1.3}, strips));
  markers.push(el("line", {x1: 60, x2: 60, y1: y0, y2: y0 + h, stroke: "#1f6feb", "stroke-width": 1.5}, strips));
});
strips.addEventListener("click", e => {
  const r = strips.getBoundingClientRect(), x = (e.clientX - r.left) * 1180 / r.width;
  setStep(Math.round((x - 60) / 1100 * (T - 1)));
});
const VERBS = ["Sleep", "Monitor", "Analyse", "Remove", "Restore", "DeployDecoy", "BlockTrafficZone", "AllowTrafficZone"];
function draw() {
  const user = new Set(REC.truth.red_user[step]), root = new Set(REC.truth.red_root[step]);
  const imp = new Set(REC.truth.impacted[step]), ev = new Set(REC.blue.proc_event[step].concat(REC.blue.net_event[step]));
  const dec = new Set(REC.blue.decoys[step].map(d => d[0]));
  for (const s in hostEls) {
    const e = hostEls[s], k = +s;
    if (e.kind !== "router") e.shape.setAttribute("fill", root.has(k) ? "#8b0000" : user.has(k) ? "#ff6b6b" : "#dfe7ef");
    e.ev.setAttribute("visibility", ev.has(k) ? "visible" : "hidden");
    e.dec.setAttribute("visibility", dec.has(k) ? "visible" : "hidden");
    e.imp.setAttribute("visibility", imp.has(k) ? "visible" : "hidden");
    e.ring.setAttribute("stroke", "none"); e.ring.removeAttribute("stroke-dasharray");
  }
  const rows = [];
  for (let a = 0; a < REC.agents.length; a++) {
    const idx = REC.blue.action[step][a], rem = REC.blue.remaining[step][a];
    const vx = REC.blue.exec_verb[step][a], hx = REC.blue.exec_host[step][a];
    const label = REC.labels[a + ":" + idx] || ("action " + idx);
    let status = rem > 0 ? "in progress (" + rem + " ticks left)" : vx > 0 ? "executed" : "idle";
    if (vx > 0 && hostEls[hx]) { hostEls[hx].ring.setAttribute("stroke", "#1f6feb"); }
    else if (rem > 0) {
      const target = REC.hosts.find(h => label.endsWith(" " + h.name));
      if (target && hostEls[target.slot]) { const r = hostEls[target.slot].ring; r.setAttribute("stroke", "#1f6feb"); r.setAttribute("stroke-dasharray", "3,2"); }
    }
    rows.push("<tr><td>blue " + a + "</td><td>" + label + "<br><i>" + status + (vx > 0 ? ": " + VERBS[vx] : "") + "</i></td></tr>");
  }
  blockLayer.innerHTML = "";
  for (const [f, t] of REC.blue.blocks[step]) {
    const p = centre(f), q = centre(t);
    el("line", {x1: p[0], y1: p[1] + 6, x2: q[0], y2: q[1] + 6, stroke: "#cf222e", "stroke-width": 2, "stroke-dasharray": "6,4"}, blockLayer);
  }
  const byType = REC.reward.by_type[step].map(r => r.reduce((a, b) => a + b, 0));
  const cumr = REC.reward.team.slice(0, step + 1).reduce((a, b) => a + b, 0);
  document.getElementById("panel").innerHTML =
    "<b>step " + step + " / " + (T - 1) + "</b>, phase " + REC.reward.phase[step] +
    "<br>reward this step " + REC.reward.team[step].toFixed(1) + " (" + __TYPES__.map((n, k) => n + " " + byType[k].toFixed(1)).join(", ") +
    ", restore cost " + REC.reward.restore_cost[step].toFixed(0) + ")<br>cumulative " + cumr.toFixed(1) +
    " (episode score " + REC.score.toFixed(1) + ")<br>red on " + new Set([...user, ...root]).size + " hosts (" + root.size +
    " privileged; true state); blocks " + REC.blue.blocks[step].length + "<table>" + rows.join("") + "</table>";
  document.getElementById("slider").value = step;
  document.getElementById("stepnum").textContent = "step " + step;
  for (const m of markers) { m.setAttribute("x1", SX(step)); m.setAttribute("x2", SX(step)); }
  document.body.dataset.step = step;
}
function setStep(s) { step = Math.max(0, Math.min(T - 1, s)); draw(); }
const slider = document.getElementById("slider");
slider.max = T - 1;
slider.addEventListener("input", () => setStep(+slider.value));
document.getElementById("prev").onclick = () => setStep(step - 1);
document.getElementById("next").onclick = () => setStep(step + 1);
document.getElementById("play").onclick = () => {
  const b = document.getElementById("play");
  if (timer) { clearInterval(timer); timer = null; b.textContent = "play"; return; }
  b.textContent = "pause";
  timer = setInterval(() => { if (step >= T - 1) { clearInterval(timer); timer = null; b.textContent = "play"; } else setStep(step + 1); },
                      +document.getElementById("speed").value);
};
draw();
</script></body></html>
"""


def render_html(record: dict, title: str | None = None) -> str:
    """The viewer page for ``record`` (a complete :mod:`acdzero_jax.evaluation.episode` record)."""
    rec = check_record(record)
    title = title or (f"{rec['source']} on {rec['engine']} -- seed {rec['seed']}, episode {rec['episode']}, "
                      f"score {rec['score']:.1f}")
    esc = lambda s: s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")  # noqa: E731
    data = json.dumps(rec, separators=(",", ":")).replace("</", "<\\/")
    return (_PAGE.replace("__TITLE__", esc(title)).replace("__DATA__", data)
            .replace("__LAYOUT__", json.dumps({str(k): v for k, v in LAYOUT.items()}))
            .replace("__BW__", str(BOX_W)).replace("__BH__", str(BOX_H)).replace("__TYPES__", json.dumps(REWARD_TYPES)))


def summary_figure(record: dict, path, title: str | None = None):
    """A static figure of the episode: true red presence per defended host over time (with the
    blue Removes / Restores on it), cumulative reward by type, and the compromised host counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = check_record(record)
    T = rec["T"]
    hosts = [h for h in rec["hosts"] if h["kind"] in ("server", "user")]
    row = {h["slot"]: i for i, h in enumerate(hosts)}
    grid = np.zeros((len(hosts), T))
    for t in range(T):
        for s in rec["truth"]["red_user"][t]:
            if s in row:
                grid[row[s], t] = 1
        for s in rec["truth"]["red_root"][t]:
            if s in row:
                grid[row[s], t] = 2
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), gridspec_kw={"height_ratios": [3, 1, 1]}, sharex=True)
    ax = axes[0]
    ax.imshow(grid, aspect="auto", interpolation="nearest", cmap=matplotlib.colors.ListedColormap(
        ["#eef2f6", "#ff6b6b", "#8b0000"]), vmin=0, vmax=2)
    for verb, marker in ((C.B_REMOVE, "|"), (C.B_RESTORE, "x")):
        ts, ys = [], []
        for t in range(T):
            for v, h in zip(rec["blue"]["exec_verb"][t], rec["blue"]["exec_host"][t]):
                if v == verb and h in row:
                    ts.append(t), ys.append(row[h])
        ax.scatter(ts, ys, marker=marker, s=12, c="#1f6feb", linewidths=0.8, label=C.BLUE_VERB_NAMES[verb])
    subnet_starts = {}
    for i, h in enumerate(hosts):
        subnet_starts.setdefault(h["subnet"], i)
    ax.set_yticks(list(subnet_starts.values()), [C.SUBNET_SHORT[s] for s in subnet_starts])
    ax.set_ylabel("host (true red: light user, dark root)")
    ax.legend(loc="upper right", fontsize=8)
    by_type = np.asarray(rec["reward"]["by_type"]).sum(-1)  # [T, 3]
    axes[1].plot(np.cumsum(rec["reward"]["team"]), color="k", label="team")
    for k, name in enumerate(REWARD_TYPES):
        axes[1].plot(np.cumsum(by_type[:, k]), label=name)
    axes[1].plot(np.cumsum(rec["reward"]["restore_cost"]), label="restore cost")
    axes[1].set_ylabel("cumulative reward")
    axes[1].legend(fontsize=8, ncol=4)
    any_red = [len(set(u) | set(r)) for u, r in zip(rec["truth"]["red_user"], rec["truth"]["red_root"])]
    axes[2].plot(any_red, color="#ff6b6b", label="hosts holding red")
    axes[2].plot([len(r) for r in rec["truth"]["red_root"]], color="#8b0000", label="privileged")
    axes[2].set_ylabel("hosts")
    axes[2].set_xlabel("step")
    axes[2].legend(fontsize=8)
    fig.suptitle(title or f"{rec['source']} on {rec['engine']}: seed {rec['seed']}, episode {rec['episode']}, "
                 f"score {rec['score']:.1f}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
