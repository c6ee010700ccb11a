// Fleet monitor page, drawing: one Plot per canvas maps two world axes (metres) onto the canvas,
// draws a metre grid with labelled axes, then obstacles (at their true radius), trails, targets
// and vehicles, and places labels so they never overlap. The top view keeps one scale (true
// proportions); the side view stretches altitude (a formation's few metres of height would
// otherwise be a flat line), and says so in its grid note.
// The glyphs are shared with the legend (glyph()), so the legend shows exactly what is drawn.
"use strict";

const MARGIN = { left: 52, right: 12, top: 10, bottom: 34 };
const FONT = "12px system-ui, sans-serif";

// 1, 2 or 5 times a power of ten: the grid step giving about `ticks` lines over `span`.
function niceStep(span, ticks) {
  const raw = span / Math.max(1, ticks);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

// One glyph per kind of thing; `ctx` is already translated to the glyph's centre.
const GLYPHS = {
  vehicle(ctx, c) { ctx.fillStyle = c; ctx.beginPath(); ctx.arc(0, 0, 5.5, 0, 2 * Math.PI); ctx.fill(); },
  stale(ctx, c) { ctx.strokeStyle = c; ctx.lineWidth = 2; ctx.beginPath(); ctx.arc(0, 0, 5, 0, 2 * Math.PI); ctx.stroke(); },
  gone(ctx) {
    ctx.strokeStyle = "#888"; ctx.lineWidth = 1.5; ctx.setLineDash([2, 2]);
    ctx.beginPath(); ctx.arc(0, 0, 5, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
    ctx.beginPath(); ctx.moveTo(-3, -3); ctx.lineTo(3, 3); ctx.moveTo(3, -3); ctx.lineTo(-3, 3); ctx.stroke();
  },
  alarm(ctx) { ctx.strokeStyle = "#d00"; ctx.lineWidth = 2.5; ctx.beginPath(); ctx.arc(0, 0, 9, 0, 2 * Math.PI); ctx.stroke(); },
  target(ctx, c) {
    ctx.strokeStyle = c; ctx.lineWidth = 1.5; ctx.beginPath();
    ctx.moveTo(-4, -4); ctx.lineTo(4, 4); ctx.moveTo(4, -4); ctx.lineTo(-4, 4); ctx.stroke();
  },
  trail(ctx, c) { ctx.strokeStyle = c; ctx.globalAlpha = 0.45; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(-10, 3); ctx.lineTo(10, -3); ctx.stroke(); ctx.globalAlpha = 1; },
  obstacle: (ctx) => obstacleShape(ctx, 0, 0, 6, "live"),
  "obstacle stale": (ctx) => obstacleShape(ctx, 0, 0, 6, "stale"),
  "obstacle ended": (ctx) => obstacleShape(ctx, 0, 0, 6, "ended"),
};

function obstacleShape(ctx, x, y, rx, health, ry = rx) {
  ctx.beginPath(); ctx.ellipse(x, y, rx, ry, 0, 0, 2 * Math.PI);
  ctx.lineWidth = 1.5;
  if (health === "live") {
    ctx.fillStyle = "rgba(230,120,0,0.22)"; ctx.fill(); ctx.strokeStyle = "#e67800"; ctx.stroke();
  } else {
    ctx.setLineDash([4, 3]); ctx.strokeStyle = health === "stale" ? "#e67800" : "#aaa";
    ctx.stroke(); ctx.setLineDash([]);
  }
}

function glyph(canvas, kind, colour) {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = 24 * dpr; canvas.height = 20 * dpr;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 12 * dpr, 10 * dpr);
  GLYPHS[kind](ctx, colour);
}

class Plot {
  // axes(p) -> [horizontal, vertical] world coordinates (m) of an NED point; equal: one scale
  // for both axes, else the vertical one fits the data (at least minSpanV metres).
  constructor(canvas, axes, hName, vName, equal = true, minSpanV = 20) {
    Object.assign(this, { canvas, axes, hName, vName, equal, minSpanV });
  }

  // Match the canvas's pixels to its box (it fills its share of the window, resized or not).
  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) { this.canvas.width = w; this.canvas.height = h; }
    this.w = w / dpr; this.h = h / dpr;
    const ctx = this.canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return ctx;
  }

  fit(points) {
    let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
    for (const [x, y, r] of points) {
      x0 = Math.min(x0, x - r); x1 = Math.max(x1, x + r);
      y0 = Math.min(y0, y - r); y1 = Math.max(y1, y + r);
    }
    if (!isFinite(x0)) [x0, x1, y0, y1] = [-10, 10, -10, 10];
    const pw = this.w - MARGIN.left - MARGIN.right, ph = this.h - MARGIN.top - MARGIN.bottom;
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    let sx, sy;
    if (this.equal) {
      const pad = 0.06 * Math.max(x1 - x0, y1 - y0, 10);
      sx = sy = Math.max(1e-6, Math.min(pw / (x1 - x0 + 2 * pad), ph / (y1 - y0 + 2 * pad)));
    } else {
      sx = Math.max(1e-6, pw / (1.12 * Math.max(x1 - x0, 10)));
      sy = Math.max(1e-6, ph / (1.12 * Math.max(y1 - y0, this.minSpanV)));
    }
    const ox = MARGIN.left + pw / 2, oy = MARGIN.top + ph / 2;
    Object.assign(this, { sx, sy });
    this.px = (x) => ox + (x - cx) * sx;
    this.py = (y) => oy - (y - cy) * sy;
    this.world = { x0: cx - pw / 2 / sx, x1: cx + pw / 2 / sx, y0: cy - ph / 2 / sy, y1: cy + ph / 2 / sy };
  }

  grid(ctx) {
    const { x0, x1, y0, y1 } = this.world;
    const stepX = niceStep(x1 - x0, (this.w - MARGIN.left - MARGIN.right) / 70);
    const stepY = this.equal ? stepX : niceStep(y1 - y0, (this.h - MARGIN.top - MARGIN.bottom) / 45);
    const left = MARGIN.left, right = this.w - MARGIN.right, top = MARGIN.top, bottom = this.h - MARGIN.bottom;
    ctx.font = FONT; ctx.lineWidth = 1; ctx.fillStyle = "#666";
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (let x = Math.ceil(x0 / stepX) * stepX; x <= x1; x += stepX) {
      const X = Math.round(this.px(x)) + 0.5;
      ctx.strokeStyle = Math.abs(x) < stepX / 2 ? "#bbb" : "#eee";
      ctx.beginPath(); ctx.moveTo(X, top); ctx.lineTo(X, bottom); ctx.stroke();
      ctx.fillText(fmtTick(x, stepX), X, bottom + 3);
    }
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    for (let y = Math.ceil(y0 / stepY) * stepY; y <= y1; y += stepY) {
      const Y = Math.round(this.py(y)) + 0.5;
      ctx.strokeStyle = Math.abs(y) < stepY / 2 ? "#bbb" : "#eee";
      ctx.beginPath(); ctx.moveTo(left, Y); ctx.lineTo(right, Y); ctx.stroke();
      ctx.fillText(fmtTick(y, stepY), left - 4, Y);
    }
    ctx.strokeStyle = "#999"; ctx.strokeRect(left + 0.5, top + 0.5, right - left, bottom - top);
    ctx.fillStyle = "#333"; ctx.textAlign = "right"; ctx.textBaseline = "bottom";
    ctx.fillText(`${this.hName} (m) \u2192`, right, this.h - 2);
    ctx.save(); ctx.translate(12, top); ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "right"; ctx.textBaseline = "middle"; ctx.fillText(`${this.vName} (m) \u2192`, 0, 0);
    ctx.restore();
    ctx.fillStyle = "#666"; ctx.textAlign = "left"; ctx.textBaseline = "bottom";
    ctx.fillText(this.equal ? `grid ${stepX} m` : `grid ${stepX} m \u00d7 ${stepY} m (${this.vName} stretched ${fmtRatio(this.sy / this.sx)}\u00d7)`, left, this.h - 2);
  }

  // snap: the monitor's snapshot; colourOf(v): a vehicle's colour; nameOf(v): its label.
  draw(snap, colourOf, nameOf) {
    const ctx = this.resize();
    ctx.clearRect(0, 0, this.w, this.h);
    const pts = [];
    for (const v of snap.vehicles) {
      for (const p of [v.position_ned_m, v.target_ned_m, ...(v.trail_ned_m || [])]) if (p) pts.push([...this.axes(p), 1]);
    }
    for (const o of snap.obstacles) pts.push([...this.axes(o.centre_ned_m), o.radius_m]);
    this.fit(pts);
    this.grid(ctx);
    ctx.save();
    ctx.beginPath(); ctx.rect(MARGIN.left, MARGIN.top, this.w - MARGIN.left - MARGIN.right, this.h - MARGIN.top - MARGIN.bottom); ctx.clip();
    const labels = new Labels(this), later = [];  // obstacle labels: after the vehicles' spots
    for (const o of snap.obstacles) {
      const [x, y] = this.axes(o.centre_ned_m), X = this.px(x), Y = this.py(y);
      obstacleShape(ctx, X, Y, o.radius_m * this.sx, o.health, o.radius_m * this.sy);
      if (o.health === "live") {  // where it will be in 2 s
        const [vx, vy] = this.axes(o.velocity_ned_mps);
        arrow(ctx, X, Y, X + vx * 2 * this.sx, Y - vy * 2 * this.sy, "#e67800");
      }
      const note = o.health === "live" ? "" : o.health === "stale" ? ` stale ${fmtAge(o.age_s)}` : " ended";
      later.push([`${o.id}${note}`, X, Y, o.health === "ended" ? "#999" : "#a50", Math.min(o.radius_m * Math.max(this.sx, this.sy), 40)]);
    }
    for (const v of snap.vehicles) {
      if (!v.position_ned_m) continue;
      const c = colourOf(v), trail = v.trail_ned_m || [];
      ctx.save(); ctx.globalAlpha = 0.45; ctx.strokeStyle = c; ctx.lineWidth = 2; ctx.beginPath();
      trail.forEach((p, i) => { const [x, y] = this.axes(p); i ? ctx.lineTo(this.px(x), this.py(y)) : ctx.moveTo(this.px(x), this.py(y)); });
      ctx.stroke(); ctx.restore();
      if (v.target_ned_m && v.link.health !== "gone") {
        const [tx, ty] = this.axes(v.target_ned_m);
        ctx.save(); ctx.translate(this.px(tx), this.py(ty)); GLYPHS.target(ctx, c); ctx.restore();
      }
    }
    for (const v of snap.vehicles) {
      if (!v.position_ned_m) continue;
      const [x, y] = this.axes(v.position_ned_m), X = this.px(x), Y = this.py(y);
      const health = v.link.health;
      ctx.save(); ctx.translate(X, Y);
      if (health === "gone") GLYPHS.gone(ctx);
      else if (health === "stale") GLYPHS.stale(ctx, colourOf(v));
      else GLYPHS.vehicle(ctx, colourOf(v));
      if (v.alarms.length && health !== "gone") GLYPHS.alarm(ctx);
      ctx.restore();
      labels.reserve(X, Y, 9);
    }
    for (const v of snap.vehicles) {
      if (!v.position_ned_m) continue;
      const [x, y] = this.axes(v.position_ned_m);
      const alarm = v.alarms.length && v.link.health !== "gone";
      const name = nameOf(v);
      const text = v.link.health === "gone" ? `${name} gone` : alarm ? `${name} ${v.alarms.join(", ")}` : name;
      labels.add(text, this.px(x), this.py(y), v.link.health === "gone" ? "#888" : alarm ? "#c00" : "#222", 7, alarm);
    }
    for (const args of later) labels.add(...args);
    labels.draw(ctx);
    ctx.restore();
  }
}

function fmtTick(x, step) { return (Math.abs(x) < step / 2 ? 0 : x).toFixed(step < 1 ? 1 : 0); }
function fmtRatio(r) { return r >= 10 ? r.toFixed(0) : r.toFixed(1); }
function fmtAge(s) { return s === null ? "" : s < 60 ? `${s.toFixed(0)} s` : `${(s / 60).toFixed(0)} min`; }

function arrow(ctx, x0, y0, x1, y1, c) {
  const len = Math.hypot(x1 - x0, y1 - y0);
  if (len < 4) return;
  const a = Math.atan2(y1 - y0, x1 - x0);
  ctx.strokeStyle = c; ctx.lineWidth = 1.5; ctx.beginPath();
  ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
  ctx.lineTo(x1 - 7 * Math.cos(a - 0.4), y1 - 7 * Math.sin(a - 0.4));
  ctx.moveTo(x1, y1); ctx.lineTo(x1 - 7 * Math.cos(a + 0.4), y1 - 7 * Math.sin(a + 0.4));
  ctx.stroke();
}

// Greedy label placement: each label takes the first of a ring of spots around its anchor that
// overlaps no placed label, no vehicle marker and stays inside the plot; further rings if all
// are taken, with a leader line back to the anchor.
class Labels {
  constructor(plot) { this.plot = plot; this.boxes = []; this.items = []; }
  reserve(x, y, r) { this.boxes.push({ x0: x - r, y0: y - r, x1: x + r, y1: y + r }); }
  add(text, x, y, colour, clear, bold = false) {
    const ctx = this.plot.canvas.getContext("2d");
    ctx.font = (bold ? "bold " : "") + FONT;
    const w = ctx.measureText(text).width + 4, h = 14;
    const inside = (b) => b.x0 >= MARGIN.left && b.x1 <= this.plot.w - MARGIN.right && b.y0 >= MARGIN.top && b.y1 <= this.plot.h - MARGIN.bottom;
    let best = null;
    for (let ring = 0; ring < 6 && !best; ring++) {
      const d = clear + 2 + ring * (h + 2);
      for (const [dx, dy] of [[1, -1], [1, 1], [-1, -1], [-1, 1], [1, 0], [-1, 0], [0, -1], [0, 1]]) {
        const bx = x + dx * d + (dx < 0 ? -w : dx === 0 ? -w / 2 : 0);
        const by = y + dy * d + (dy < 0 ? -h : dy === 0 ? -h / 2 : 0);
        const b = { x0: bx, y0: by, x1: bx + w, y1: by + h };
        if (inside(b) && !this.boxes.some((o) => b.x0 < o.x1 && o.x0 < b.x1 && b.y0 < o.y1 && o.y0 < b.y1)) { best = b; break; }
      }
    }
    if (!best) best = { x0: x + clear, y0: y - clear - h, x1: x + clear + w, y1: y - clear };
    this.boxes.push(best);
    // the gap between the anchor and the nearest point of its label: a leader line past one ring
    const gap = Math.hypot(Math.max(best.x0 - x, 0, x - best.x1), Math.max(best.y0 - y, 0, y - best.y1));
    this.items.push({ text, colour, bold, box: best, x, y, far: gap > clear + 6 });
  }
  draw(ctx) {
    for (const it of this.items) {
      if (it.far) {
        const lx = Math.min(Math.max(it.x, it.box.x0), it.box.x1), ly = Math.min(Math.max(it.y, it.box.y0), it.box.y1);
        ctx.strokeStyle = it.colour; ctx.globalAlpha = 0.6; ctx.lineWidth = 1;
        ctx.beginPath(); ctx.moveTo(it.x, it.y); ctx.lineTo(lx, ly); ctx.stroke(); ctx.globalAlpha = 1;
      }
      ctx.fillStyle = "rgba(255,255,255,0.8)"; ctx.fillRect(it.box.x0, it.box.y0, it.box.x1 - it.box.x0, it.box.y1 - it.box.y0);
      ctx.font = (it.bold ? "bold " : "") + FONT; ctx.fillStyle = it.colour;
      ctx.textAlign = "left"; ctx.textBaseline = "middle";
      ctx.fillText(it.text, it.box.x0 + 2, (it.box.y0 + it.box.y1) / 2);
    }
  }
}
