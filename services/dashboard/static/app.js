// The dashboard page: renders the view snapshot of /api/view, then each one /api/events pushes.
// Plain DOM (textContent only: names and task texts come from the fleet, never parsed as HTML).
"use strict";

let view = null;

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

function fill(tableId, rows) {
  document.querySelector(`#${tableId} tbody`).replaceChildren(...rows);
}

function ago(ns) {
  if (!ns) return "-";
  const s = Math.max(0, Math.round(Date.now() / 1000 - ns / 1e9));
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min`;
  return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
}

function clock(ns) {
  return ns ? new Date(ns / 1e6).toLocaleTimeString() : "-";
}

function length(seconds) {
  const s = Math.round(seconds);
  return s < 60 ? `${seconds.toFixed(1)} s` : `${Math.floor(s / 60)} min ${s % 60} s`;
}

function shortId(id) {  // request ids are often uuids: the start is enough to tell them apart on screen
  return id.length > 12 ? el("span", {title: id}, `${id.slice(0, 8)}…`) : id;
}

function figures(f) {
  return Object.entries(f).map(([k, v]) => `${k} ${Number.isInteger(v) ? v : v.toFixed(3)}`).join(", ") || "-";
}

function made(p) {  // the learner's word on a version: trained, recalibrated (and its wheel scale), shipped
  if (!p.change) return "-";
  const scale = p.wheel_scale && (p.wheel_scale[0] !== 1 || p.wheel_scale[1] !== 1)
    ? ` (wheels ${p.wheel_scale.map(x => x.toFixed(3)).join(", ")})` : "";
  return p.change + scale;
}

function pct(x) {
  return `${x > 0 ? "+" : ""}${(100 * x).toFixed(1)} %`;
}

function render(v) {
  view = v;
  const live = v.policies.live.control || "-";
  const claimed = v.requests.open.reduce((n, r) => n + r.claimed, 0);
  const accepted = v.workers.reduce((n, w) => n + w.recordings, 0);
  document.getElementById("n-robots").textContent = v.robots.length;
  document.getElementById("n-open").textContent = v.requests.open.length;
  document.getElementById("n-claimed").textContent = claimed;
  document.getElementById("n-recordings").textContent = accepted;
  document.getElementById("n-live").textContent = live;

  fill("robots", v.robots.map(r => el("tr", {"data-id": r.id},
    el("td", {}, r.user), el("td", {}, r.robot), el("td", {class: "age", "data-since": r.since_ns}, ago(r.since_ns)),
    el("td", {}, r.request_id ? shortId(r.request_id) : "-"))));
  document.getElementById("services").replaceChildren(
    ...v.services.map(s => el("span", {class: "chip", "data-name": s.name}, s.name)));

  fill("requests", v.requests.open.map(r => el("tr", {"data-id": r.request_id},
    el("td", {}, shortId(r.request_id)), el("td", {}, r.task), el("td", {}, r.policy),
    el("td", {class: "num"}, `${r.done}/${r.episodes}`), el("td", {class: "num claimed"}, r.claimed),
    el("td", {class: "num free"}, r.free),
    el("td", {}, r.claims.map(c => `${c.user}/${c.robot}`).join(", ") || "-"))));
  const counts = Object.entries(v.requests.counts).map(([k, n]) => `${n} ${k}`).join(", ");
  document.getElementById("request-counts").textContent = counts ? `all requests: ${counts}` : "";

  fill("workers", v.workers.map(w => el("tr", {"data-user": w.user},
    el("td", {}, w.user + (w.disabled ? " (disabled)" : "")), el("td", {class: "num recordings"}, w.recordings),
    el("td", {class: "num total"}, length(w.total_s)), el("td", {class: "num rejected"}, w.rejected),
    el("td", {}, clock(w.last_ns)))));

  fill("versions", [...v.policies.versions].reverse().map(p => el("tr", {"data-version": p.version},
    el("td", {}, p.version, ...(p.live ? [el("span", {class: "badge live"}, "live")] : [])),
    el("td", {}, p.parent || "-"), el("td", {class: "made"}, made(p)), el("td", {class: "num"}, p.episodes),
    el("td", {class: "num"}, p.steps), el("td", {class: "figures"}, figures(p.figures)))));

  const m = v.motors;
  document.getElementById("fleet-ratio").textContent = m.fleet_ratio === null ? "" :
    `fleet: left / right ${m.fleet_ratio.toFixed(3)}; a robot more than ${Math.round(m.tolerance * 100)} % ` +
    "off it has a motor the fleet's wheel scale does not fit";
  fill("motors", m.robots.map(r => el("tr", {"data-id": r.id},
    el("td", {}, r.id), el("td", {class: "num"}, r.measured),
    el("td", {class: "num ratio"}, r.ratio === null ? "-" : r.ratio.toFixed(3)),
    r.check ? el("td", {class: "num bad check"}, `${pct(r.off)}: check its motors`)
            : el("td", {class: "num"}, r.off === null ? "-" : pct(r.off)))));

  fill("recent", v.recent.map(e => el("tr", {},
    el("td", {}, clock(e.time_ns)), el("td", {}, e.user), el("td", {}, e.robot),
    el("td", {}, e.mode + (e.policy_version ? ` ${e.policy_version}` : "")), el("td", {class: "num"}, length(e.duration_s)),
    el("td", {}, e.stop_reason),
    e.accepted ? el("td", {class: "ok"}, "accepted") : el("td", {class: "bad"}, `rejected: ${e.reason}`))));

  policyChart(v.curve.policy);
  episodeChart(v.curve.episodes, v.curve.window);
  document.getElementById("updated").textContent = v.updated_ns ? `last event ${clock(v.updated_ns)}` : "no events yet";
  document.getElementById("footer").textContent =
    `applied: ${Object.entries(v.seq).map(([s, n]) => `${s} #${n}`).join(", ")}` +
    (v.unknown_events || v.malformed_events ? `; skipped ${v.unknown_events} unknown, ${v.malformed_events} unreadable` : "");
}

// ---- charts: a small line chart in SVG, y in [0, 1] ----------------------------------------------

const SVG = "http://www.w3.org/2000/svg";
const BOX = {w: 480, h: 220, l: 40, r: 12, t: 26, b: 34};  // the legend sits above the plot

function svg(tag, attrs, text) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function lineChart(id, xLabel, series, xs) {
  const root = document.getElementById(id);
  const lo = Math.min(...xs), hi = Math.max(...xs);
  const span = hi > lo ? hi - lo : 1;
  const X = x => BOX.l + (xs.length === 1 ? 0.5 : (x - lo) / span) * (BOX.w - BOX.l - BOX.r);
  const Y = y => BOX.t + (1 - y) * (BOX.h - BOX.t - BOX.b);
  const parts = [];
  for (const y of [0, 0.25, 0.5, 0.75, 1]) {
    parts.push(svg("line", {class: "grid", x1: BOX.l, x2: BOX.w - BOX.r, y1: Y(y), y2: Y(y)}));
    parts.push(svg("text", {x: BOX.l - 6, y: Y(y) + 4, "text-anchor": "end"}, y.toFixed(2)));
  }
  parts.push(svg("line", {class: "axis", x1: BOX.l, x2: BOX.w - BOX.r, y1: Y(0), y2: Y(0)}));
  if (xs.length) {
    for (const x of xs.length === 1 ? [lo] : [lo, hi]) {
      parts.push(svg("text", {x: X(x), y: Y(0) + 14, "text-anchor": "middle"}, x));
    }
  }
  parts.push(svg("text", {x: (BOX.l + BOX.w) / 2, y: BOX.h - 4, "text-anchor": "middle"}, xLabel));
  let legendX = BOX.l + 6;
  for (const s of series) {
    const pts = s.points.filter(p => Number.isFinite(p[1]));
    if (pts.length > 1) {
      parts.push(svg("polyline", {class: "line", stroke: s.color, points: pts.map(p => `${X(p[0])},${Y(p[1])}`).join(" ")}));
    }
    for (const p of pts.length <= 40 ? pts : []) {
      const dot = svg("circle", {cx: X(p[0]), cy: Y(p[1]), r: 3.5, fill: s.color});
      dot.append(svg("title", {}, `${p[2] || ""} ${s.name} ${p[1].toFixed(3)}`));
      parts.push(dot);
    }
    parts.push(svg("rect", {x: legendX, y: 6, width: 10, height: 10, fill: s.color}));
    parts.push(svg("text", {x: legendX + 14, y: 15}, s.name));
    legendX += 24 + 7 * s.name.length;
  }
  if (!xs.length) {
    parts.push(svg("text", {x: (BOX.l + BOX.w) / 2, y: BOX.h / 2, "text-anchor": "middle"}, "no data yet"));
  }
  root.replaceChildren(...parts);
}

function policyChart(points) {
  // x: the fleet episodes each version was trained on; where every version says the same (e.g. 0,
  // trained in simulation only), the version's number instead, so that the curve still reads left to right.
  const episodes = points.map(p => p.episodes);
  const byEpisodes = new Set(episodes).size > 1;
  const xs = byEpisodes ? episodes : points.map((_, i) => i + 1);
  const series = [["success_rate", "#1d4ed8"], ["spl", "#c2410c"]].map(([name, color]) => ({
    name, color, points: points.map((p, i) => [xs[i], p.figures[name], p.version]),
  })).filter(s => s.points.some(p => Number.isFinite(p[1])));
  lineChart("chart-policy", byEpisodes ? "fleet episodes trained on" : "control version", series,
    series.length ? xs : []);
}

function episodeChart(points, window) {
  const xs = points.map(p => p.n);
  lineChart("chart-episodes", "uploads", [
    {name: "accepted", color: "#1d4ed8", points: points.map(p => [p.n, p.acceptance])},
    {name: "goal reached", color: "#c2410c", points: points.map(p => [p.n, p.goal_rate])},
  ], xs);
  document.getElementById("episodes-caption").textContent =
    `Over the last ${window} uploads at each upload: the share accepted, and of the accepted the share ` +
    "that reached the goal (from the gateway's episode events).";
}

// ---- live updates --------------------------------------------------------------------------------

function connect() {
  const conn = document.getElementById("conn");
  const source = new EventSource("/api/events");
  source.addEventListener("view", e => {
    conn.textContent = "live";
    conn.className = "conn up";
    render(JSON.parse(e.data));
  });
  source.onerror = () => {  // EventSource reconnects on its own (the server asks for 1 s)
    conn.textContent = "reconnecting";
    conn.className = "conn down";
  };
}

setInterval(() => {  // ages tick between updates
  for (const td of document.querySelectorAll("td.age")) td.textContent = ago(Number(td.dataset.since));
}, 1000);

fetch("/api/view").then(r => r.json()).then(v => { if (!view && v.seq) render(v); }).catch(() => {});
connect();
