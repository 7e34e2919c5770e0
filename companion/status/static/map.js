// companion live map: frames from /ws (see companion/status/view.py, map_snapshot) drawn as SVG
// in ENU metres (x east, y = -north). No external scripts: the page works offline.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const TRAIL_POINTS = 150;        // positions kept per vehicle for its trail
const TRAIL_MIN_STEP_M = 0.5;    // a new trail point once a vehicle moved this far
const RECONNECT_MS = 1000;       // WebSocket reconnect delay
const FIT_MARGIN = 0.08;         // share of the view left around everything on "fit"
const MARKER_PX = 6;             // vehicle marker radius on screen
const EARTH_RADIUS_M = 6378137;  // cursor lat/lon: local tangent-plane approximation

const $ = (id) => document.getElementById(id);
const svg = $("map");
const layers = {
  geometry: $("layer-geometry"), rings: $("layer-rings"), trails: $("layer-trails"),
  goals: $("layer-goals"), traffic: $("layer-traffic"), vehicles: $("layer-vehicles"),
};
const trails = new Map();   // vehicle id -> [[e, n], ...]
const markers = new Map();  // vehicle id -> {g, circle, halo, label, ringD, ringW, trail, goal, link, row}
let frame = null;
let view = null;            // {x, y, w, h} in SVG units; null: fit to content
let userView = false;

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function metresPerPixel() {
  const r = svg.getBoundingClientRect();
  if (!view || r.width === 0 || r.height === 0) return 1;
  return Math.max(view.w / r.width, view.h / r.height);
}

function fit() {
  if (!frame) return;
  const xs = [], ys = [];
  const v = frame.vehicles;
  const r = frame.radii.danger_m;
  for (let i = 0; i < v.id.length; i++) {
    if (v.e[i] !== null) { xs.push(v.e[i] - r, v.e[i] + r); ys.push(-v.n[i] - r, -v.n[i] + r); }
    if (v.goal_e[i] !== null) { xs.push(v.goal_e[i]); ys.push(-v.goal_n[i]); }
  }
  for (const o of frame.obstacles) {
    xs.push(o.center[0] - o.danger_radius_m, o.center[0] + o.danger_radius_m);
    ys.push(-o.center[1] - o.danger_radius_m, -o.center[1] + o.danger_radius_m);
  }
  for (const t of trails.values()) for (const [e, n] of t) { xs.push(e); ys.push(-n); }
  for (const list of [frame.polygons, frame.fence]) {
    for (const p of list) for (const [e, n] of p.points) { xs.push(e); ys.push(-n); }
  }
  if (!xs.length) { xs.push(-100, 100); ys.push(-100, 100); }
  let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const pad = Math.max(x1 - x0, y1 - y0, 50) * FIT_MARGIN;
  view = { x: x0 - pad, y: y0 - pad, w: x1 - x0 + 2 * pad, h: y1 - y0 + 2 * pad };
  applyView();
}

function applyView() {
  svg.setAttribute("viewBox", `${view.x} ${view.y} ${view.w} ${view.h}`);
}

function marker(id) {
  let m = markers.get(id);
  if (m) return m;
  const ringW = el("circle", { class: "ring-warning" }, layers.rings);
  const ringD = el("circle", { class: "ring-danger" }, layers.rings);
  const trail = el("polyline", { class: "trail" }, layers.trails);
  const link = el("line", { class: "goal-link" }, layers.goals);
  const goal = el("path", { class: "goal" }, layers.goals);
  const g = el("g", { class: "vehicle", "data-id": id }, layers.vehicles);
  const halo = el("circle", { class: "halo" }, g);
  const circle = el("circle", {}, g);
  const label = el("text", {}, g);
  const row = document.createElement("tr");
  row.dataset.id = id;
  $("vehicles").tBodies[0].appendChild(row);
  m = { g, circle, halo, label, ringD, ringW, trail, goal, link, row };
  markers.set(id, m);
  return m;
}

function fmt(x, digits) {
  return x === null || x === undefined ? "-" : Number(x).toFixed(digits);
}

function drawGeometry(mpp) {
  layers.geometry.replaceChildren();
  const band = frame.radii.obstacle_warning_band_m;
  for (const o of frame.obstacles) {
    const [e, n] = o.center;
    el("circle", { class: "obstacle-warning", cx: e, cy: -n, r: o.danger_radius_m + band,
                   "stroke-width": mpp }, layers.geometry);
    el("circle", { class: "obstacle", cx: e, cy: -n, r: o.danger_radius_m, "stroke-width": mpp,
                   "data-name": o.name }, layers.geometry);
  }
  const pts = (p) => p.points.map(([e, n]) => `${e},${-n}`).join(" ");
  for (const p of frame.polygons) el("polygon", { class: "polygon", points: pts(p), "stroke-width": mpp }, layers.geometry);
  for (const p of frame.fence) el("polygon", { class: "fence", points: pts(p), "stroke-width": 2 * mpp }, layers.geometry);
  for (const r of frame.routes) el("polyline", { class: "route", points: pts(r), "stroke-width": mpp }, layers.geometry);
  layers.traffic.replaceChildren();
  for (const t of frame.traffic) {
    const g = el("g", { class: "traffic", transform: `translate(${t.e},${-t.n})` }, layers.traffic);
    el("circle", { r: MARKER_PX * mpp * 0.8, "stroke-width": mpp }, g);
    if (t.kind === "adsb") {
      // A manned aircraft: its protection radius and where it will be in 30 s.
      el("circle", { class: "protect", r: t.protect_h_m, "stroke-width": mpp }, g);
      el("line", { class: "protect", x1: 0, y1: 0, x2: 30 * t.vel[0], y2: -30 * t.vel[1], "stroke-width": mpp }, g);
    }
    el("text", { x: MARKER_PX * mpp * 1.3, y: -MARKER_PX * mpp, "font-size": 11 * mpp }, g).textContent = t.label || t.id;
  }
}

function render() {
  if (!frame) return;
  if (!userView) fit();
  const mpp = metresPerPixel();
  const v = frame.vehicles;
  const rD = frame.radii.danger_m, rW = frame.radii.warning_m;
  const showW = $("show-warning").checked, showD = $("show-danger").checked, showT = $("show-trails").checked;
  drawGeometry(mpp);
  const seen = new Set();
  const counts = {};
  for (let i = 0; i < v.id.length; i++) {
    const id = String(v.id[i]);
    seen.add(id);
    counts[v.state[i]] = (counts[v.state[i]] || 0) + 1;
    const m = marker(id);
    const has = v.e[i] !== null;
    const x = has ? v.e[i] : 0, y = has ? -v.n[i] : 0;
    let cls = `vehicle ${v.state[i]}`;
    if (v.yielding[i]) cls += " yielding";
    if (v.escaping[i]) cls += " escaping";
    m.g.setAttribute("class", cls);
    m.g.setAttribute("transform", `translate(${x},${y})`);
    m.g.setAttribute("data-e", has ? v.e[i] : "");
    m.g.setAttribute("data-n", has ? v.n[i] : "");
    m.g.style.display = has ? "" : "none";
    m.circle.setAttribute("r", MARKER_PX * mpp);
    m.circle.setAttribute("stroke-width", mpp);
    m.halo.setAttribute("r", MARKER_PX * mpp * 1.9);
    m.halo.setAttribute("stroke-width", 2.5 * mpp);
    m.label.setAttribute("x", MARKER_PX * mpp * 1.3);
    m.label.setAttribute("y", -MARKER_PX * mpp);
    m.label.setAttribute("font-size", 11 * mpp);
    m.label.textContent = v.name[i] || v.sysid[i];
    for (const [ring, r, on] of [[m.ringD, rD, showD], [m.ringW, rW, showW]]) {
      ring.setAttribute("cx", x); ring.setAttribute("cy", y); ring.setAttribute("r", r);
      ring.setAttribute("stroke-width", mpp);
      ring.style.display = has && on ? "" : "none";
    }
    if (has) {
      const t = trails.get(id) || [];
      const last = t[t.length - 1];
      if (!last || Math.hypot(last[0] - v.e[i], last[1] - v.n[i]) >= TRAIL_MIN_STEP_M) {
        t.push([v.e[i], v.n[i]]);
        if (t.length > TRAIL_POINTS) t.shift();
        trails.set(id, t);
      }
      m.trail.setAttribute("points", t.map(([e, n]) => `${e},${-n}`).join(" "));
      m.trail.setAttribute("stroke-width", 1.5 * mpp);
    }
    m.trail.style.display = has && showT ? "" : "none";
    if (v.goal_e[i] !== null) {
      const gx = v.goal_e[i], gy = -v.goal_n[i], s = MARKER_PX * mpp;
      m.goal.setAttribute("d", `M${gx - s},${gy - s}L${gx + s},${gy + s}M${gx - s},${gy + s}L${gx + s},${gy - s}`);
      m.goal.setAttribute("stroke-width", 1.5 * mpp);
      m.link.setAttribute("x1", x); m.link.setAttribute("y1", y);
      m.link.setAttribute("x2", gx); m.link.setAttribute("y2", gy);
      m.link.setAttribute("stroke-width", mpp);
      m.link.style.display = has && !v.arrived[i] ? "" : "none";
    }
    const avoid = [v.yielding[i] ? "yield" : "", v.escaping[i] ? "escape" : ""].filter(Boolean).join(",") || "-";
    m.row.className = v.state[i];
    m.row.innerHTML = "";
    for (const c of [v.sysid[i], v.name[i] || "-", v.state[i], v.mode[i] || "-", v.armed[i] ? "yes" : "no",
                     fmt(v.goal_distance_m[i], 1), avoid, fmt(v.age_s[i], 1),
                     has ? `${fmt(v.lat[i], 6)}, ${fmt(v.lon[i], 6)}` : "-"]) {
      const td = document.createElement("td");
      td.textContent = c;
      m.row.appendChild(td);
    }
  }
  for (const [id, m] of markers) {
    if (!seen.has(id)) {
      for (const e of [m.g, m.ringD, m.ringW, m.trail, m.goal, m.link, m.row]) e.remove();
      markers.delete(id);
      trails.delete(id);
    }
  }
  const parts = Object.entries(counts).map(([s, n]) => `${n} ${s}`);
  $("summary").textContent = `${v.id.length} vehicles (${parts.join(", ")}), t = ${frame.t_s.toFixed(1)} s`;
}

// Integer columns of the wire format (view.py, map_snapshot) to metres, degrees and seconds;
// null where a vehicle has no position yet.
function decode(f) {
  const v = f.vehicles;
  const scaled = (col, k) => col.map((x, i) => (v.has_pos[i] ? x / k : null));
  v.e = scaled(v.east_cm, 100); v.n = scaled(v.north_cm, 100); v.u = scaled(v.up_cm, 100);
  v.lat = scaled(v.lat_e7, 1e7); v.lon = scaled(v.lon_e7, 1e7);
  v.goal_distance_m = scaled(v.goal_distance_cm, 100); v.age_s = scaled(v.age_ms, 1000);
  v.goal_e = v.goal_east_cm.map((x) => x / 100); v.goal_n = v.goal_north_cm.map((x) => x / 100);
  return f;
}

function connect() {
  const proto = location.protocol === "https:" ? "wss://" : "ws://";
  const ws = new WebSocket(proto + location.host + "/ws" + location.search);
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "up"; };
  ws.onmessage = (ev) => { frame = decode(JSON.parse(ev.data)); render(); };
  ws.onclose = () => {
    $("conn").textContent = "disconnected"; $("conn").className = "down";
    setTimeout(connect, RECONNECT_MS);
  };
}

function svgPoint(ev) {
  const r = svg.getBoundingClientRect();
  const mpp = metresPerPixel();
  // preserveAspectRatio="xMidYMid meet": the view is centred in the element.
  const cx = view.x + view.w / 2 + (ev.clientX - r.left - r.width / 2) * mpp;
  const cy = view.y + view.h / 2 + (ev.clientY - r.top - r.height / 2) * mpp;
  return [cx, cy];
}

svg.addEventListener("mousemove", (ev) => {
  if (!view) return;
  const [x, y] = svgPoint(ev);
  let text = `E ${x.toFixed(1)} m  N ${(-y).toFixed(1)} m`;
  if (frame && frame.origin) {
    const lat0 = frame.origin.lat_deg * Math.PI / 180;
    const lat = frame.origin.lat_deg + (-y / EARTH_RADIUS_M) * 180 / Math.PI;
    const lon = frame.origin.lon_deg + (x / (EARTH_RADIUS_M * Math.cos(lat0))) * 180 / Math.PI;
    text += `  (${lat.toFixed(6)}, ${lon.toFixed(6)})`;
  }
  $("cursor").textContent = text;
  if (drag) {
    view.x = drag.x - (ev.clientX - drag.cx) * drag.mpp;
    view.y = drag.y - (ev.clientY - drag.cy) * drag.mpp;
    applyView();
  }
});

let drag = null;
svg.addEventListener("mousedown", (ev) => {
  if (!view) return;
  userView = true;
  drag = { x: view.x, y: view.y, cx: ev.clientX, cy: ev.clientY, mpp: metresPerPixel() };
});
window.addEventListener("mouseup", () => { drag = null; });
svg.addEventListener("wheel", (ev) => {
  if (!view) return;
  ev.preventDefault();
  userView = true;
  const [x, y] = svgPoint(ev);
  const k = ev.deltaY > 0 ? 1.25 : 0.8;
  view = { x: x - (x - view.x) * k, y: y - (y - view.y) * k, w: view.w * k, h: view.h * k };
  applyView();
  render();
}, { passive: false });
$("fit").addEventListener("click", () => { userView = false; render(); });
for (const id of ["show-warning", "show-danger", "show-trails"]) $(id).addEventListener("change", render);
window.addEventListener("resize", render);
connect();
