// Fleet monitor page: polls /api/snapshot (the same JSON as `companion monitor --once --json`
// plus trails) and draws a top and a side view, and the same table and alarms as the terminal.
"use strict";

const POLL_MS = 250;
let updates = 0;

function fmt(x, digits = 1) { return x === null || x === undefined ? "-" : x.toFixed(digits); }
function near(n) { return n ? `${n.id} ${fmt(n.distance_m)}/${n.clearance_m >= 0 ? "+" : ""}${fmt(n.clearance_m)}` : "-"; }

function colour(v) {
  if (v.link.health === "gone") return "#999";
  return v.alarms.length ? "#d00" : "#1565c0";
}

// A view maps two world axes onto a canvas with one scale (true proportions, true radii).
function fit(points, canvas) {
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const [x, y, r] of points) {
    x0 = Math.min(x0, x - r); x1 = Math.max(x1, x + r);
    y0 = Math.min(y0, y - r); y1 = Math.max(y1, y + r);
  }
  if (!isFinite(x0)) { [x0, x1, y0, y1] = [-10, 10, -10, 10]; }
  const pad = 0.08 * Math.max(x1 - x0, y1 - y0, 10);
  x0 -= pad; x1 += pad; y0 -= pad; y1 += pad;
  const s = Math.min(canvas.width / (x1 - x0), canvas.height / (y1 - y0));
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  return { s, px: (x) => canvas.width / 2 + (x - cx) * s, py: (y) => canvas.height / 2 - (y - cy) * s };
}

// axes(p) -> [horizontal, vertical] world coordinates of an NED point.
function draw(canvas, snap, axes) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const pts = [];
  for (const v of snap.vehicles) {
    if (v.position_ned_m) pts.push([...axes(v.position_ned_m), 1]);
    if (v.target_ned_m) pts.push([...axes(v.target_ned_m), 1]);
    for (const p of v.trail_ned_m || []) pts.push([...axes(p), 0]);
  }
  for (const o of snap.obstacles) pts.push([...axes(o.centre_ned_m), o.radius_m]);
  const m = fit(pts, canvas);
  ctx.lineWidth = 1;
  for (const o of snap.obstacles) {
    const [x, y] = axes(o.centre_ned_m);
    ctx.beginPath(); ctx.arc(m.px(x), m.py(y), o.radius_m * m.s, 0, 2 * Math.PI);
    ctx.fillStyle = "rgba(230,120,0,0.25)"; ctx.fill(); ctx.strokeStyle = "#e67800"; ctx.stroke();
    ctx.fillStyle = "#a50"; ctx.fillText(o.id, m.px(x) + 3, m.py(y) - 3);
  }
  for (const v of snap.vehicles) {
    if (!v.position_ned_m) continue;
    const c = colour(v);
    const trail = v.trail_ned_m || [];
    ctx.strokeStyle = c; ctx.globalAlpha = 0.4; ctx.beginPath();
    trail.forEach((p, i) => { const [x, y] = axes(p); i ? ctx.lineTo(m.px(x), m.py(y)) : ctx.moveTo(m.px(x), m.py(y)); });
    ctx.stroke(); ctx.globalAlpha = 1;
    const [tx, ty] = axes(v.target_ned_m);
    ctx.strokeStyle = "#2a2"; ctx.beginPath();
    ctx.moveTo(m.px(tx) - 4, m.py(ty) - 4); ctx.lineTo(m.px(tx) + 4, m.py(ty) + 4);
    ctx.moveTo(m.px(tx) + 4, m.py(ty) - 4); ctx.lineTo(m.px(tx) - 4, m.py(ty) + 4); ctx.stroke();
    const [x, y] = axes(v.position_ned_m);
    ctx.fillStyle = c; ctx.beginPath(); ctx.arc(m.px(x), m.py(y), 5, 0, 2 * Math.PI); ctx.fill();
    ctx.fillText(String(v.id), m.px(x) + 6, m.py(y) - 6);
  }
  ctx.fillStyle = "#555"; ctx.fillText(`10 m = ${(10 * m.s).toFixed(0)} px`, 6, canvas.height - 6);
}

function row(v) {
  const d = v.decision, p = v.position_ned_m;
  return [v.id, v.status || "-", v.mode || "-", v.armed === null ? "-" : v.armed ? "yes" : "no",
    p ? p.map((x) => fmt(x)).join(" ") : "-", fmt(v.speed_mps), fmt(v.distance_to_target_m),
    near(v.nearest_obstacle), near(v.nearest_neighbour),
    d ? `${d.feasible ? "ok" : "INFEASIBLE"} ${d.group}/${d.part}` : "-",
    d ? fmt(d.compute_ms, 2) : "-", fmt(v.age_s), `${v.link.health} ${fmt(v.link.rate_hz, 0)} Hz`,
    v.alarms.join(", ")];
}

function show(snap) {
  document.getElementById("fleet").textContent = snap.fleet;
  const t = snap.mission && snap.mission.time_s !== null ? `t = ${fmt(snap.mission.time_s)} s` : "no mission go yet";
  document.getElementById("clock").textContent = t;
  document.getElementById("counts").textContent =
    `${snap.vehicles.length} vehicles, ${snap.alarms} alarming, ${snap.messages} messages`;
  const e = snap.errors;
  document.getElementById("errors").textContent = e.total ? `${e.total} bad samples (${Object.keys(e.by_key).join(", ")})` : "";
  const body = document.querySelector("#vehicles tbody");
  body.replaceChildren(...snap.vehicles.map((v) => {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = v.id;
    tr.className = v.link.health === "gone" ? "gone" : v.alarms.length ? "alarm" : "";
    for (const cell of row(v)) { const td = document.createElement("td"); td.textContent = cell; tr.append(td); }
    return tr;
  }));
  draw(document.getElementById("top"), snap, (p) => [p[1], p[0]]);
  draw(document.getElementById("side"), snap, (p) => [p[0], -p[2]]);
  updates += 1;
  const u = document.getElementById("updates");
  u.textContent = u.dataset.updates = String(updates);
  document.getElementById("updated").textContent = new Date(snap.time_s * 1000).toISOString();
}

async function poll() {
  try {
    const r = await fetch("/api/snapshot", { cache: "no-store" });
    const snap = await r.json();
    if (snap.vehicles) show(snap);
  } catch (err) {
    document.getElementById("clock").textContent = `monitor unreachable (${err})`;
  }
  setTimeout(poll, POLL_MS);
}
poll();
