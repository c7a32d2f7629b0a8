// vptorch studio: draws GET /api/state and turns the teacher's mouse into POST requests.
// Task coordinates are the target image's pixels (x right, y down); the page only scales them.
"use strict";

const canvas = document.getElementById("canvas");
const ctx = canvas.getContext("2d");
const plot = document.getElementById("rewards");
const pctx = plot.getContext("2d");
const band = document.createElement("canvas");
const $ = (id) => document.getElementById(id);

let state = null;
let view = { scale: 1, ox: 0, oy: 0 };
let drag = null;          // {index, x, y}: the grabbed mean point and where the mouse is
let polling = null;
window.studio = {
  redraws: 0, lastRoundTripMs: null, state: () => state,
  labelBoxes: [],  // [x, y, w, h] of the via-points' dots, then of their time labels
  // Page coordinates of a point in task coordinates (for tests that drive the mouse).
  pagePoint: (p) => {
    const rect = canvas.getBoundingClientRect();
    const [x, y] = toCanvas(p);
    return [rect.left + x * rect.width / canvas.width, rect.top + y * rect.height / canvas.height];
  },
};

function variance() { return Math.pow(10, parseFloat($("variance").value)); }
function timeStd() { return parseFloat($("timing").value); }  // 0: the grabbed time exactly

function layout() {
  const { width, height } = state.canvas;
  const margin = 20;
  const scale = Math.min((canvas.width - 2 * margin) / width, (canvas.height - 2 * margin) / height);
  view = { scale, ox: (canvas.width - scale * width) / 2, oy: (canvas.height - scale * height) / 2 };
}
const toCanvas = ([x, y]) => [view.ox + view.scale * x, view.oy + view.scale * y];
const toTask = (cx, cy) => [(cx - view.ox) / view.scale, (cy - view.oy) / view.scale];

function polyline(points, style, width) {
  if (!points.length) return;
  ctx.beginPath();
  points.forEach((p, i) => { const [x, y] = toCanvas(p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  ctx.strokeStyle = style; ctx.lineWidth = width; ctx.lineJoin = ctx.lineCap = "round";
  ctx.stroke();
}

function draw() {
  if (!state) return;
  layout();
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  // the task's canvas: everything is clipped to it (a wide prior's samples go far off it)
  const [x0, y0] = toCanvas([0, 0]);
  const [x1, y1] = toCanvas([state.canvas.width, state.canvas.height]);
  ctx.strokeStyle = "#e3e6ea"; ctx.lineWidth = 1;
  ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
  ctx.save();
  ctx.beginPath(); ctx.rect(x0, y0, x1 - x0, y1 - y0); ctx.clip();
  // A mixture (the obstacle) draws every component, each as opaque as its weight; a single
  // policy is the one component of weight 1.
  const parts = state.components || [{ mean: state.mean, std: state.std, weight: 1 }];
  parts.forEach((part, k) => drawBand(part, color(k)[0], 0.16 * Math.max(part.weight, 0.15)));
  for (const stroke of state.strokes) polyline(stroke, "rgba(120, 128, 140, 0.55)", 3 * view.scale);
  for (const path of state.samples) polyline(path, "rgba(80, 130, 215, 0.5)", 1);
  parts.forEach((part, k) => {
    const line = color(k)[1];
    ctx.globalAlpha = Math.max(part.weight, 0.25);
    polyline(part.mean, line, 2.5);
    ctx.globalAlpha = 1;
  });
  ctx.restore();
  if (state.components) drawWeights(parts);
  // via-points with their times; one at an uncertain time also shows its time posterior:
  // dots on the mean path at the posterior's nodes, the more opaque the likelier that moment
  ctx.font = "11px system-ui"; ctx.textAlign = "left";
  // Labels go where they hide the least of the dots and the labels placed before them:
  // beside the dot, one row or two above or below, right or left (up-right first). The
  // times of 30 via-points along a word met there; a long label covered its neighbours'.
  const labels = [], taken = [];  // taken: [x, y, w, h] of the dots and labels drawn so far
  for (const v of state.via_points) {
    if (v.time_posterior) drawWhen(v.time_posterior);
    const [x, y] = toCanvas(v.position);
    ctx.beginPath(); ctx.arc(x, y, 5, 0, 2 * Math.PI);
    ctx.fillStyle = "#d9480f"; ctx.fill();
    taken.push([x - 5, y - 5, 10, 10]);
    // an uncertain time: as given, then → the posterior's mean time
    const given = v.time_std ? `${v.time.toFixed(2)}±${v.time_std.toFixed(2)}`
      : v.time_window ? `${v.time_window[0].toFixed(2)}–${v.time_window[1].toFixed(2)}` : v.time.toFixed(2);
    const label = v.time_posterior ? `${given} → ${v.time_posterior.mean_time.toFixed(2)}` : given;
    labels.push([label, x, y, Boolean(v.time_posterior)]);
  }
  const hidden = (bx, by, w) => taken.reduce((sum, [tx, ty, tw, th]) =>
    sum + Math.max(0, Math.min(bx + w, tx + tw) - Math.max(bx, tx))
      * Math.max(0, Math.min(by + 14, ty + th) - Math.max(by, ty)), 0);
  // the long (posterior) labels last, on white, on top of the short ones
  labels.sort((a, b) => a[3] - b[3]);
  for (const [label, x, y, long] of labels) {
    const w = ctx.measureText(label).width + 4;
    const spots = [-18, 6, -32, 20].flatMap((dy) => [[x + 5, y + dy], [x - 5 - w, y + dy]]);
    const scored = spots.map(([sx, sy]) => [hidden(sx, sy, w), sx, sy]);  // each spot once
    const [, bx, by] = scored.reduce((best, c) => (c[0] < best[0] ? c : best));
    if (long) { ctx.fillStyle = "rgba(255, 255, 255, 0.9)"; ctx.fillRect(bx, by, w, 14); }
    ctx.fillStyle = "#7a2a08"; ctx.fillText(label, bx + 2, by + 11);
    taken.push([bx, by, w, 14]);
  }
  window.studio.labelBoxes = taken;
  if (drag) {  // where the grabbed point will go
    const [gx, gy] = toCanvas(drag.path[drag.index]);
    ctx.setLineDash([4, 4]); ctx.strokeStyle = "#d9480f"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(gx, gy); ctx.lineTo(drag.x, drag.y); ctx.stroke(); ctx.setLineDash([]);
    ctx.beginPath(); ctx.arc(drag.x, drag.y, 6, 0, 2 * Math.PI); ctx.strokeStyle = "#d9480f"; ctx.stroke();
    ctx.fillStyle = "#7a2a08"; ctx.fillText(`t = ${state.times[drag.index].toFixed(3)} s`, drag.x + 9, drag.y + 4);
  }
  drawRewards();
  controls();
  window.studio.redraws += 1;
}

const COMPONENT_COLORS = [["#4285f4", "#173f8a"], ["#f08c00", "#a34f00"],
  ["#2f9e44", "#1b5e29"], ["#ae3ec9", "#6a1b80"], ["#e03131", "#8a1010"], ["#1098ad", "#0b5f6b"]];
const color = (k) => COMPONENT_COLORS[k % COMPONENT_COLORS.length];  // [band, line]

// ±2σ band: the union of the per-time 2σ ellipses (axis-aligned: per-axis std), drawn
// opaque offscreen and laid on once, so overlapping ellipses do not darken each other
function drawBand(part, color, alpha) {
  band.width = canvas.width; band.height = canvas.height;
  const bctx = band.getContext("2d");
  bctx.fillStyle = color;
  part.mean.forEach((p, i) => {
    const [x, y] = toCanvas(p);
    const [sx, sy] = part.std[i];
    bctx.beginPath();
    bctx.ellipse(x, y, Math.min(Math.max(2 * sx * view.scale, 0.5), 4 * canvas.width),
                 Math.min(Math.max(2 * sy * view.scale, 0.5), 4 * canvas.height), 0, 0, 2 * Math.PI);
    bctx.fill();
  });
  ctx.globalAlpha = alpha; ctx.drawImage(band, 0, 0); ctx.globalAlpha = 1;
}

function drawWeights(parts) {  // the mixture's weights, top left, in each component's colour
  ctx.font = "12px system-ui"; ctx.textAlign = "left";
  parts.forEach((part, k) => {
    ctx.fillStyle = color(k)[1];
    ctx.fillText(`component ${k}: weight ${part.weight.toFixed(3)}`, 12, 20 + 16 * k);
  });
}

function meanAt(t) {  // the mean path at time t, linear between the page's times
  const ts = state.times, n = ts.length;
  const u = Math.min(Math.max((t - ts[0]) / (ts[n - 1] - ts[0]), 0), 1) * (n - 1);
  const i = Math.min(Math.floor(u), n - 2), f = u - i;
  const [a, b] = [state.mean[i], state.mean[i + 1]];
  return [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
}

function drawWhen(posterior) {
  const top = Math.max(...posterior.density);
  posterior.times.forEach((t, g) => {
    const [x, y] = toCanvas(meanAt(t));
    const share = posterior.density[g] / top;
    if (share < 0.02) return;  // nodes the posterior all but rules out
    ctx.globalAlpha = share;
    ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI);
    ctx.fillStyle = "#f08c00"; ctx.fill();
  });
  ctx.globalAlpha = 1;
}

function drawRewards() {
  const r = state.rewards, s = state.reward_samples;
  const W = plot.width, H = plot.height, m = { l: 48, r: 8, t: 8, b: 28 };
  pctx.clearRect(0, 0, W, H);
  pctx.strokeStyle = "#b8c1cc"; pctx.lineWidth = 1;
  pctx.strokeRect(m.l, m.t, W - m.l - m.r, H - m.t - m.b);
  pctx.fillStyle = "#4a5a6b"; pctx.font = "11px system-ui";
  pctx.fillText("samples", W / 2 - 18, H - 6);
  if (!r.length) return;
  // Negative rewards span decades (a prior's -769 to a taught word's -13): then the axis is
  // logarithmic in -R, still with better (higher) rewards up.
  const logAxis = r.every((v) => v < 0);
  const f = logAxis ? (v) => -Math.log10(-v) : (v) => v;
  const lo = Math.min(...r), hi = Math.max(...r), xmax = Math.max(...s, 1);
  const span = f(hi) - f(lo) || 1;
  const X = (v) => m.l + (W - m.l - m.r) * v / xmax;
  const Y = (v) => H - m.b - (H - m.t - m.b) * (f(v) - f(lo)) / span;
  if (logAxis) { pctx.fillText("log", 4, H / 2); }
  pctx.textAlign = "right";
  // In the 44 px left of the axis: -0.000277 was cut to ".000277"; small or huge as -2.8e-4.
  const label = (v) => (Math.abs(v) >= 1e-2 && Math.abs(v) < 1e4) || v === 0
    ? v.toPrecision(3) : v.toExponential(1);
  pctx.fillText(label(hi), m.l - 4, m.t + 9);
  pctx.fillText(label(lo), m.l - 4, H - m.b);
  pctx.textAlign = "left";
  pctx.fillText("0", m.l, H - m.b + 12);
  pctx.textAlign = "right"; pctx.fillText(String(xmax), W - m.r, H - m.b + 12); pctx.textAlign = "left";
  pctx.beginPath();
  r.forEach((v, i) => { i ? pctx.lineTo(X(s[i]), Y(v)) : pctx.moveTo(X(s[i]), Y(v)); });
  pctx.strokeStyle = "#2f9e44"; pctx.lineWidth = 2; pctx.stroke();
  pctx.fillStyle = "#2f9e44";
  r.forEach((v, i) => { pctx.beginPath(); pctx.arc(X(s[i]), Y(v), 2.5, 0, 2 * Math.PI); pctx.fill(); });
  $("reward-text").textContent = `now ${r[r.length - 1].toPrecision(4)} after ${state.samples_used} samples, iteration ${state.iteration}`;
}

function controls() {
  const running = state.running;
  $("undo").disabled = !state.can_undo;
  $("redo").disabled = !state.can_redo;
  $("reset").disabled = running;
  $("learn").disabled = running;
  $("pause").disabled = !running;
  $("prior").disabled = running;
  showPrior();
  const l = state.learning;
  $("progress-bar").style.width = l ? `${100 * l.done / l.requested}%` : "0";
  $("status").textContent = running
    ? `learning: ${l.done} / ${l.requested} iterations` + (state.pending ? `, ${state.pending} via-point(s) waiting` : "")
    : `iteration ${state.iteration}, ${state.via_points.length} via-point(s) since`;
  if (state.error) $("error").textContent = state.error;
}

async function api(path, body) {
  const options = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
  const response = await fetch(path, options);
  const data = await response.json();
  if (!response.ok) { $("error").textContent = data.error; showPrior(); return null; }
  $("error").textContent = "";
  state = data;
  draw();
  schedulePoll();
  return data;
}

function schedulePoll() {
  if (state && state.running && !polling) {
    polling = setInterval(async () => {
      const response = await fetch("/api/state");
      state = await response.json();
      draw();
      if (!state.running) { clearInterval(polling); polling = null; }
    }, 250);
  }
}

// --------------------------------------------------------------------- the teacher's mouse
function nearestMean(cx, cy) {  // over every component's mean path, for a mixture
  let best = 0, bestPath = state.mean, bestDistance = Infinity;
  for (const path of (state.components || [{ mean: state.mean }]).map((c) => c.mean)) {
    path.forEach((p, i) => {
      const [x, y] = toCanvas(p);
      const d = (x - cx) ** 2 + (y - cy) ** 2;
      if (d < bestDistance) { bestDistance = d; best = i; bestPath = path; }
    });
  }
  return { index: best, path: bestPath, distance: Math.sqrt(bestDistance) };
}

function mouse(event) {
  const rect = canvas.getBoundingClientRect();
  return [(event.clientX - rect.left) * canvas.width / rect.width, (event.clientY - rect.top) * canvas.height / rect.height];
}

canvas.addEventListener("mousedown", (event) => {
  if (!state) return;
  const [x, y] = mouse(event);
  // Grabbing the mean path takes that point's time; a click elsewhere takes the time of the
  // nearest mean point, and the via-point goes where the button is released.
  const near = nearestMean(x, y);
  drag = { index: near.index, path: near.path, x, y };
  draw();
});
canvas.addEventListener("mousemove", (event) => {
  if (!drag) return;
  [drag.x, drag.y] = mouse(event);
  draw();
});
window.addEventListener("mouseup", async (event) => {
  if (!drag) return;
  const [x, y] = mouse(event);
  const index = drag.index;
  drag = null;
  const started = performance.now();
  const body = { time: state.times[index], position: toTask(x, y), variance: variance() };
  if (timeStd() > 0) body.time_std = timeStd();
  await api("/api/via-points", body);
  window.studio.lastRoundTripMs = performance.now() - started;
});

// --------------------------------------------------------------------- buttons and sliders
$("undo").onclick = () => api("/api/undo", {});
$("redo").onclick = () => api("/api/redo", {});
$("reset").onclick = () => api("/api/reset", {});
$("learn").onclick = () => api("/api/learn", { iterations: parseInt($("iterations").value, 10) });
$("pause").onclick = () => api("/api/pause", {});
$("variance").oninput = () => { $("variance-value").textContent = variance().toPrecision(2); };
$("variance").oninput();
$("timing").oninput = () => {
  const s = timeStd();
  $("timing-value").textContent = s > 0 ? `± ${s.toFixed(2)} s (unsure when)` : "exact";
};
$("timing").oninput();
$("prior").onchange = () => api("/api/correction-prior", { prior: $("prior").value });

// The prior the session uses, and only the ones its task offers (named by the session).
function showPrior() {
  const prior = state && state.correction_prior;
  if (!prior) return;
  const menu = $("prior");
  if (menu.options.length === 0) {
    for (const [value, label] of Object.entries(prior.labels)) menu.add(new Option(label, value));
  }
  for (const option of menu.options) option.disabled = !prior.choices.includes(option.value);
  menu.value = prior.prior;
}

function contextFromSliders() {
  const c = {};
  for (const key of ["rotation", "scale_x", "scale_y"]) {
    c[key] = parseFloat($(key).value);
    $(`${key}-value`).textContent = $(key).value;
  }
  return c;
}
for (const key of ["rotation", "scale_x", "scale_y"]) {
  $(key).addEventListener("change", () => api("/api/context", contextFromSliders()));
  $(key).addEventListener("input", contextFromSliders);
}

// A mixture's page (the obstacle) says what its colours are.
function mixturePage() {
  $("hint").textContent = "Two solutions: each coloured path is a component of the mixture, " +
    "as opaque as its weight. Drag a point of one to where the point should pass at that " +
    "moment (or click): the via-point re-weighs the components by how well each explains it. " +
    "Unsure when? Set a timing uncertainty first. Then learn, pause, correct, learn.";
  $("target-label").textContent = state.target_label || "the disc and the goal";
  $("mean-label").textContent = "component means";  // in the colours listed on the canvas
}

(async () => {
  await api("/api/state");
  if (state.components) mixturePage();
  $("task-name").textContent = `· ${state.task}`;
  if (state.context !== undefined && state.contextual) $("context-panel").hidden = false;
  contextFromSliders();
})();
