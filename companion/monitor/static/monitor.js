// Fleet monitor page: polls /api/snapshot (the same JSON as `companion monitor --once --json`
// plus trails), draws the top and side views (plot.js), the legend, and the same table and
// alarms as the terminal. Vehicles are coloured by a chosen field: by formation while more than
// one is in view (several formations, or the airspace: every fleet), else by status, until the
// operator picks one. A formation is named within its fleet, so the airspace tells "pair" of
// fleet north from "pair" of fleet south (`north/pair`); vehicles are `fleet/id` there too.
// Below, one row per formation: waypoint "i of n", ETA, the last command and its answers, the
// fence; a "fence clr m" column (distance to the fence's nearest edge) once a fence is known.
"use strict";

const POLL_MS = 250;
const STATUS_COLOURS = {
  starting: "#9e9e9e", takeoff: "#8e24aa", positioning: "#f9a825", ready: "#00897b",
  flying: "#1565c0", arrived: "#2e7d32", landing: "#6d4c41", failsafe: "#d50000",
  stopped: "#455a64", gone: "#888888",
};
const PALETTE = ["#1565c0", "#2e7d32", "#8e24aa", "#f9a825", "#00897b", "#6d4c41", "#c2185b", "#455a64"];
// What a vehicle can be coloured by: a name and the value it takes (undefined: not carried).
const COLOUR_BY = {
  status: (v) => v.status,
  group: (v) => (v.decision ? v.decision.group : undefined),
  formation: (v) => (v.formation === null ? undefined : formationOf(v)),
};
let colourBy = "status";
let chosen = false;  // the operator picked a colouring: no automatic switch any more
let manyFleets = false;  // the snapshot holds vehicles of more than one fleet
// Palette colours handed out per field in order of first appearance, so two formations (or
// groups) in view never share a colour while there are fewer than the palette's 8, and a
// vehicle keeps its colour as others come and go.
const assigned = { group: new Map(), formation: new Map() };
let updates = 0;
let last = null;

function formationOf(v) {
  const name = v.formation || "(unnamed)";
  return manyFleets ? `${v.fleet}/${name}` : name;
}
function nameOf(v) { return manyFleets ? `${v.fleet}/${v.id}` : String(v.id); }

function fmt(x, digits = 1) { return x === null || x === undefined ? "-" : x.toFixed(digits); }
// `id d/clr`; a vehicle or obstacle of another fleet than v's is named `fleet/id` (as the terminal)
function near(n, v) {
  if (!n) return "-";
  const name = n.fleet === v.fleet ? n.id : `${n.fleet}/${n.id}`;
  return `${name} ${fmt(n.distance_m)}/${n.clearance_m >= 0 ? "+" : ""}${fmt(n.clearance_m)}`;
}

function colourOf(v) {
  if (v.link.health === "gone") return STATUS_COLOURS.gone;
  const value = COLOUR_BY[colourBy](v);
  if (value === undefined || value === null) return "#9e9e9e";
  if (colourBy === "status") return STATUS_COLOURS[value] || "#9e9e9e";
  const key = colourBy === "formation" ? `${v.fleet}/${v.formation}` : String(value);
  const given = assigned[colourBy];
  if (!given.has(key)) given.set(key, PALETTE[given.size % PALETTE.length]);
  return given.get(key);
}

function item(kind, colour, text) {
  const li = document.createElement("li");
  const c = document.createElement("canvas");
  glyph(c, kind, colour);
  const span = document.createElement("span");
  span.textContent = text;
  li.dataset.legend = text;
  li.dataset.colour = colour;
  li.append(c, span);
  return li;
}

// The legend lists what this snapshot shows: one entry per colour in use, then the symbols.
function legend(snap) {
  const values = new Map();
  for (const v of snap.vehicles) {
    if (v.link.health === "gone") continue;
    const value = COLOUR_BY[colourBy](v);
    if (value !== undefined && value !== null) values.set(String(value), colourOf(v));
  }
  const entries = [...values].sort().map(([value, c]) => item("vehicle", c, colourBy === "status" ? value : `${colourBy} ${value}`));
  entries.push(item("alarm", "#d00", "alarm (see the table)"), item("stale", "#555", "stale: silent"),
    item("gone", "#888", "gone: process left"), item("target", "#555", "target (its colour)"),
    item("trail", "#555", "trail, last minute"), item("obstacle", "", "obstacle, true radius, arrow: next 2 s"),
    item("obstacle stale", "", "obstacle track stale"), item("obstacle ended", "", "obstacle track ended"));
  document.getElementById("legend").replaceChildren(...entries);
}

function colourChoices(snap) {
  const select = document.getElementById("colour-by");
  const have = Object.keys(COLOUR_BY).filter((k) => snap.vehicles.some((v) => COLOUR_BY[k](v) !== undefined && COLOUR_BY[k](v) !== null));
  const now = [...select.options].map((o) => o.value);
  const formations = new Set(snap.vehicles.filter((v) => v.formation !== null).map((v) => `${v.fleet}/${v.formation}`));
  const auto = formations.size > 1 ? "formation" : "status";
  if (have.join() === now.join() && (chosen || colourBy === auto)) return;
  select.replaceChildren(...have.map((k) => { const o = document.createElement("option"); o.value = o.textContent = k; return o; }));
  if (!chosen) colourBy = auto;
  if (!have.includes(colourBy)) colourBy = "status";
  select.value = colourBy;
}

// The header: one fleet's name, or the airspace's fleets, a lost one (every token gone) marked.
function fleets(snap) {
  document.getElementById("what").hidden = snap.fleet === null;  // "fleet NAME", or "airspace"
  document.getElementById("fleet").textContent = snap.fleet === null ? "airspace" : snap.fleet;
  const list = document.getElementById("fleets");
  list.replaceChildren(...(snap.fleet === null ? snap.fleets : []).map((f) => {
    const span = document.createElement("span");
    span.dataset.fleet = f.name;
    span.className = f.health;
    const clock = f.mission && f.mission.time_s !== null ? `t = ${fmt(f.mission.time_s)} s` : "no go yet";
    span.textContent = `${f.name}: ${f.health === "lost" ? "lost (every vehicle gone)" : clock}, ${f.vehicles} vehicles`;
    return span;
  }));
}

function clockCell(c) {
  if (!c || c.offset_ms === null) return "-";
  return `${c.offset_ms >= 0 ? "+" : ""}${c.offset_ms.toFixed(1)}${c.time_base === "gps" ? " gps" : ""}`;
}

function row(v) {
  const d = v.decision, p = v.position_ned_m;
  const status = v.link.health === "gone" && v.last_status ? `gone (was ${v.last_status})` : v.status || "-";
  return [v.id, v.fleet, v.formation === null ? "-" : v.formation || "(unnamed)", status, v.mode || "-", v.armed === null ? "-" : v.armed ? "yes" : "no",
    p ? p.map((x) => fmt(x)).join(" ") : "-", fmt(v.speed_mps), fmt(v.distance_to_target_m),
    near(v.nearest_obstacle, v), near(v.nearest_neighbour, v), fenceClearanceCell(v.fence),
    d ? `${d.feasible ? "ok" : "INFEASIBLE"} ${d.group}/${d.part}` : "-",
    d ? fmt(d.compute_ms, 2) : "-", fmt(v.age_s), clockCell(v.clock), `${v.link.health} ${fmt(v.link.rate_hz, 0)} Hz`,
    v.alarms.join(", ")];
}

// The formations' table, cell for cell as the terminal's (companion/monitor/table.py): what
// the bus does not tell is "—", never a guess.
const UNKNOWN = "\u2014";
function waypointCell(f) {
  const w = f.waypoint;
  if (!w) return UNKNOWN;
  return `${w.i} of ${w.n === null ? UNKNOWN : w.n}${w.agree ? "" : " (members differ)"}`;
}
function etaCell(f) {
  if (f.eta.s !== null) return `${f.eta.s.toFixed(1)} s`;
  return UNKNOWN + (f.eta.why ? ` (${f.eta.why})` : "");
}
function commandCell(f) {
  const c = f.command;
  if (!c) return UNKNOWN;
  return `${c.action} seq ${c.seq}, ${fmt(c.age_s)} s ago${c.heard ? "" : " (only its answers heard)"}`;
}
function answersCell(f) {
  const c = f.command;
  if (!c) return UNKNOWN;
  const accepted = c.answers.filter((a) => a.accepted === true).map((a) => a.id);
  const refused = new Map();
  for (const a of c.answers.filter((a) => a.accepted === false)) {
    if (!refused.has(a.reason)) refused.set(a.reason, []);
    refused.get(a.reason).push(a.id);
  }
  const silent = c.answers.filter((a) => a.accepted === null).map((a) => a.id);
  const parts = accepted.length ? [`accepted ${accepted.join(",")}`] : [];
  for (const [reason, ids] of refused) parts.push(`REFUSED ${ids.join(",")}: ${reason}`);
  if (silent.length) parts.push(`no answer heard ${silent.join(",")}`);
  return parts.join("; ");
}
function fenceClearanceCell(fence) {
  if (!fence || fence.clearance_m === null) return "-";
  return `${fence.clearance_m >= 0 ? "+" : ""}${fence.clearance_m.toFixed(1)}`;
}
function fenceCell(f) {
  const fence = f.fence;
  if (!fence) return UNKNOWN;
  let text;
  if (!fence.zones) text = "no fence";
  else {
    const parts = fence.inclusion_vertices.length ? [`inclusion ${fence.inclusion_vertices.join("+")} vertices`] : [];
    if (fence.inclusion_circles) parts.push(`${fence.inclusion_circles} inclusion circles`);
    parts.push(`${fence.exclusions} exclusion${fence.exclusions === 1 ? "" : "s"}`);
    parts.push(`margin ${fence.margin_m} m`);
    text = parts.join(", ");
  }
  text += ` (${fence.source}${fence.from_px4 ? ", from_px4: PX4's plan at setup not on the bus" : ""})`;
  if (!fence.agree) text += "; MEMBERS DIFFER: " + fence.members.map((m) => `${m.id} ${m.source || UNKNOWN}`).join(", ");
  return text;
}
function formations(snap) {
  const list = snap.formations || [];
  const table = document.getElementById("formations");
  table.hidden = list.length === 0;
  table.classList.toggle("airspace", snap.fleet === null);
  document.querySelector("#formations tbody").replaceChildren(...list.map((f) => {
    const tr = document.createElement("tr");
    tr.dataset.formation = `${f.fleet}/${f.name}`;
    tr.className = (f.command && f.command.refused) || (f.fence && !f.fence.agree) ? "refused" : "";
    return cells(tr, [f.fleet, f.name || "(unnamed)", f.members.join(","), waypointCell(f),
      etaCell(f), commandCell(f), answersCell(f), fenceCell(f)]);
  }));
}

function cells(tr, values) {
  for (const value of values) { const td = document.createElement("td"); td.textContent = value; tr.append(td); }
  return tr;
}

function show(snap) {
  last = snap;
  manyFleets = new Set(snap.vehicles.map((v) => v.fleet)).size > 1;
  fleets(snap);
  const clock = document.getElementById("clock");
  clock.className = "";
  clock.textContent = snap.fleet === null ? "" : snap.mission && snap.mission.time_s !== null ? `t = ${fmt(snap.mission.time_s)} s` : "no mission go yet";
  document.getElementById("counts").textContent =
    `${snap.vehicles.length} vehicles, ${snap.alarms} alarming, ${snap.messages} messages`;
  const gone = snap.vehicles.filter((v) => v.link.health === "gone").length;
  const flight = document.getElementById("flight");
  const over = snap.vehicles.length > 0 && gone === snap.vehicles.length;
  flight.className = over ? "over" : "";
  flight.textContent = over ? "flight over: every vehicle is gone" : gone ? `${gone} gone` : "";
  const e = snap.errors;
  document.getElementById("errors").textContent = e.total ? `${e.total} bad samples (${Object.keys(e.by_key).join(", ")})` : "";
  colourChoices(snap);
  // as the terminal: a fleet column for the airspace, a formation column once one is named
  const table = document.getElementById("vehicles");
  table.classList.toggle("airspace", snap.fleet === null);
  table.classList.toggle("named", snap.vehicles.some((v) => v.formation));
  table.classList.toggle("fenced", snap.vehicles.some((v) => v.fence));
  document.querySelector("#vehicles tbody").replaceChildren(...snap.vehicles.map((v) => {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = `${v.fleet}/${v.id}`;
    tr.className = v.link.health === "gone" ? "gone" : v.alarms.length ? "alarm" : "";
    tr.dataset.colour = colourOf(v);  // the colour it is drawn in
    return cells(tr, row(v));
  }));
  formations(snap);
  document.querySelector("#obstacles tbody").replaceChildren(...snap.obstacles.map((o) => {
    const tr = document.createElement("tr");
    tr.dataset.obstacle = `${o.fleet}/${o.id}`;
    tr.className = o.health === "live" ? "" : o.health;
    return cells(tr, [o.id, o.health, o.centre_ned_m.map((x) => fmt(x)).join(" "),
      fmt(Math.hypot(...o.velocity_ned_mps)), fmt(o.radius_m), fmt(o.age_s)]);
  }));
  document.getElementById("obstacles").hidden = snap.obstacles.length === 0;
  legend(snap);
  redraw();
  updates += 1;
  const u = document.getElementById("updates");
  u.textContent = u.dataset.updates = String(updates);
  document.getElementById("updated").textContent = new Date(snap.time_s * 1000).toISOString();
}

const views = [
  new Plot(document.getElementById("top"), (p) => [p[1], p[0]], "east", "north"),
  new Plot(document.getElementById("side"), (p) => [p[0], -p[2]], "north", "altitude", false),
];
function redraw() { if (last) for (const view of views) view.draw(last, colourOf, nameOf); }
new ResizeObserver(redraw).observe(document.querySelector("main"));
document.getElementById("colour-by").addEventListener("change", (ev) => { colourBy = ev.target.value; chosen = true; if (last) { legend(last); redraw(); } });

async function poll() {
  try {
    const r = await fetch("/api/snapshot", { cache: "no-store" });
    const snap = await r.json();
    if (snap.vehicles) show(snap);
  } catch (err) {
    const clock = document.getElementById("clock");
    clock.className = "down";
    clock.textContent = `monitor unreachable (${err.message || err}): showing the last snapshot`;
  }
  setTimeout(poll, POLL_MS);
}
poll();
