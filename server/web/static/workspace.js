// PPAM Lab plot workspace: live telemetry, stored-run review, overlays and comparison with the
// offline simulation, drawn with the vendored uPlot. All plots share one time axis and cursor.
"use strict";

const LIVE_SPAN_S = 10;          // what a live plot follows
const LIVE_KEEP = 60000;         // live samples kept for scrolling back (~20 min at 50 Hz)
const EVENT_COLORS = { "trip": "#d62728", "gain change": "#ff7f0e", "stop": "#9467bd", "valve test": "#17becf" };

const S = {
  catalog: [], byName: {}, runs: [],
  mode: "live", runId: null, overlayRun: null, simulation: false,
  view: null,            // {min, max} chosen by the user, or null (whole run / live follow)
  paused: false,
  live: { runId: null, t: [], ch: {} },
  data: { t: [], ch: {}, decimated: false },
  over: null,            // {label, t, ch}
  events: [],
  plots: [], nextPlot: 1,
  fetchTimer: null, fetchSeq: 0, ws: null, dirty: false, review: null, differences: null,
};

const $ = (id) => document.getElementById(id);
const el = (tag, attrs = {}, ...kids) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") e.textContent = v; else if (k.startsWith("on")) e.addEventListener(k.slice(2), v); else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
};
const fmt = (x, d = 2) => (x === null || x === undefined || Number.isNaN(x)) ? "–" : Number(x).toFixed(d);

async function getJSON(url) {
  const r = await fetch(url, { credentials: "same-origin" });
  if (!r.ok) throw new Error(`${url}: ${r.status} ${await r.text()}`);
  return r.json();
}

// ---- channels and series ------------------------------------------------------------------------
// what each channel is and how it is drawn comes with the catalog (GET /api/channels)
const isValve = (name) => S.byName[name]?.group === "valves";
const isExhaust = (name) => Boolean(S.byName[name]?.drawn_negative);
function channelLabel(name) {
  const c = S.byName[name];
  if (!c) return name;
  return isExhaust(name) ? `${c.label} (drawn negative)` : `${c.label} (${c.unit})`;
}
function shown(name, values) { return isExhaust(name) ? values.map((v) => (v === null ? null : -v)) : values; }

function seriesFor(name, overlay) {
  const dashed = Boolean(S.byName[name]?.desired);
  return {
    label: (overlay ? `${S.over.label} ` : "") + channelLabel(name),
    // the overlay: the same hue, translucent and dotted
    stroke: (S.byName[name]?.color || "#444444") + (overlay ? "99" : ""), width: overlay ? 1.3 : 1.5,
    dash: overlay ? [2, 3] : dashed ? [6, 4] : undefined, scale: isValve(name) ? "v" : "y", spanGaps: true,
    value: (u, v) => fmt(v, isValve(name) ? 0 : 3),
  };
}

function unitsOf(plot) {
  const units = [...new Set(plot.channels.filter((c) => !isValve(c)).map((c) => S.byName[c]?.unit))].filter(Boolean);
  return units.join(", ");
}

// ---- the plots ----------------------------------------------------------------------------------
function addPlot(spec) {
  const n = S.nextPlot++;
  const plot = { n, title: spec.title, channels: [...spec.channels], u: null, card: null, chart: null };
  const picker = el("div", { class: "picker", role: "group", "aria-label": `Channels of plot ${n}` });
  for (const c of S.catalog) {
    const box = el("input", { type: "checkbox", value: c.name });
    box.checked = plot.channels.includes(c.name);
    box.addEventListener("change", () => {
      plot.channels = S.catalog.map((x) => x.name).filter((nm) => picker.querySelector(`input[value="${nm}"]`).checked);
      build(plot);
    });
    picker.append(el("label", {}, box, ` ${c.label} (${c.unit})`));
  }
  const title = el("h3", { text: `${n}. ${plot.title}` });
  plot.card = el("article", { class: "plot", "aria-label": `Plot ${n}: ${plot.title}` },
    el("header", {}, title,
      el("details", {}, el("summary", { text: "Channels" }), picker),
      el("button", { type: "button", text: "PNG", "aria-label": `Export plot ${n} as PNG`, onclick: () => exportPng(plot) }),
      el("button", { type: "button", text: "✕", "aria-label": `Remove plot ${n}`, onclick: () => removePlot(plot) })),
    plot.chart = el("div", { class: "chart" }));
  $("plots").append(plot.card);
  S.plots.push(plot);
  layout();
  build(plot);
  return plot;
}

function removePlot(plot) {
  plot.u?.destroy();
  plot.card.remove();
  S.plots = S.plots.filter((p) => p !== plot);
  layout();
}

function layout() {
  $("plots").classList.toggle("single", S.plots.length === 1);
  requestAnimationFrame(resizeAll);
}

// the legend as drawn (every entry shown: an overlay doubles them), 46 px before the first draw
function legendHeight(plot) {
  const drawn = plot.chart.querySelector(".u-legend");
  return drawn ? drawn.getBoundingClientRect().height : 46;
}

// The least height of a chart whose plot area is as tall as its longest value-axis label, drawn
// along it (in a 28 px plot, beside an overlay's and a simulation's long legend, "valves open"
// read "lves open"): the top padding, that label, the time axis and its label.
function leastChartHeight(plot) {
  const u = plot.u;
  if (!u) return 120;
  let longest = 0;
  for (const a of u.axes) {
    if (a.side % 2 === 0 || !a.label) continue;
    u.ctx.font = a.labelFont[0];
    longest = Math.max(longest, u.ctx.measureText(a.label).width / devicePixelRatio);
  }
  const time = u.axes[0];
  return Math.max(120, Math.ceil(12 + longest + 12 + time._size + (time.label ? time.labelSize : 0)));
}

function chartSize(plot) {
  const r = plot.chart.getBoundingClientRect();
  const height = Math.max(leastChartHeight(plot), Math.floor(r.height - legendHeight(plot) - 4));
  return { width: Math.max(200, Math.floor(r.width)), height };
}
function resize(plot) { if (plot.u) plot.u.setSize(chartSize(plot)); }

// every row of plots at least as tall as its tallest card needs (header, least chart, legend):
// #plots scrolls rather than a card overflowing onto the next
function resizeAll() {
  const need = Math.max(0, ...S.plots.map((p) => p.card.querySelector("header").offsetHeight + leastChartHeight(p)
    + legendHeight(p) + 6));
  $("plots").style.gridAutoRows = `minmax(${Math.ceil(need)}px, 1fr)`;
  S.plots.forEach(resize);
}

function eventsPlugin() {
  return {
    hooks: {
      draw: (u) => {
        const ctx = u.ctx, [x0, x1] = [u.scales.x.min, u.scales.x.max];
        ctx.save();
        ctx.lineWidth = 1.5 * devicePixelRatio;
        ctx.font = `${10 * devicePixelRatio}px sans-serif`;
        for (const e of S.events) {
          if (e.t_s === null || e.t_s < x0 || e.t_s > x1 || !(e.category in EVENT_COLORS)) continue;
          const x = Math.round(u.valToPos(e.t_s, "x", true));
          ctx.strokeStyle = ctx.fillStyle = EVENT_COLORS[e.category];
          ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
          ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
          ctx.fillText(e.category, x + 3 * devicePixelRatio, u.bbox.top + 11 * devicePixelRatio);
        }
        ctx.restore();
      },
    },
  };
}

function wheelPlugin() {
  return {
    hooks: {
      ready: (u) => {
        u.over.addEventListener("wheel", (ev) => {
          ev.preventDefault();
          const { min, max } = u.scales.x;
          if (min === null || max === null) return;
          const span = max - min;
          if (ev.shiftKey || Math.abs(ev.deltaX) > Math.abs(ev.deltaY)) {
            const d = Math.sign(ev.deltaX || ev.deltaY) * span * 0.1;
            userView(min + d, max + d);
          } else {
            const at = u.posToVal(ev.offsetX, "x"), k = ev.deltaY < 0 ? 0.8 : 1.25;
            userView(at - (at - min) * k, at + (max - at) * k);
          }
        }, { passive: false });
        u.over.addEventListener("dblclick", () => resetZoom());
      },
    },
  };
}

// A value axis as wide as its longest tick label (uPlot's fixed 50 px cuts a long one at the
// canvas's edge); uPlot asks again while the ticks change (cycleNum), settled after the second.
function axisSize(u, values, axisIdx, cycleNum) {
  const axis = u.axes[axisIdx];
  if (cycleNum > 1) return axis._size;
  const longest = (values ?? []).reduce((a, v) => (String(v).length > a.length ? String(v) : a), "");
  u.ctx.font = axis.font[0];
  return Math.ceil(axis.ticks.size + axis.gap + u.ctx.measureText(longest).width / devicePixelRatio + 4);
}

function build(plot) {
  plot.u?.destroy();
  const series = [{ label: "t (s)", value: (u, v) => fmt(v, 3) }];
  for (const c of plot.channels) series.push(seriesFor(c, false));
  if (S.over) for (const c of plot.channels) if (c in S.over.ch) series.push(seriesFor(c, true));
  const hasValves = plot.channels.some(isValve);
  const axes = [{ label: "time (s)" }, { label: unitsOf(plot), scale: "y", size: axisSize }];
  // short enough for the axis's height at any size (the legend says the exhausts are negative)
  if (hasValves) axes.push({ label: "valves open", scale: "v", side: 1, grid: { show: false }, size: axisSize });
  const opts = {
    ...chartSize(plot), series, axes,
    padding: [12, 8, 0, 0],  // room above the plot for the top tick's label (uPlot's own leaves it cut at the edge)
    scales: { x: { time: false, auto: true }, y: { auto: true }, v: { auto: false, range: [-4.5, 2.5] } }, // inlets 0-2 up, exhausts 0/2/4 down
    // a drag selects a time range; we apply it to every plot (uPlot's own zoom would move one)
    cursor: { sync: { key: "ppam", setSeries: false }, drag: { x: true, y: false, setScale: false } },
    legend: { live: true },
    plugins: [eventsPlugin(), wheelPlugin()],
    hooks: { setSelect: [onSelect] },
  };
  plot.u = new uPlot(opts, plotData(plot), plot.chart);
  layout();  // the legend's own height is known once drawn
  applyView(plot);
}

function onSelect(u) {
  const { left, width } = u.select;
  if (width < 3) return;
  const min = u.posToVal(left, "x"), max = u.posToVal(left + width, "x");
  u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
  userView(min, max);
}

// every zoom and pan comes here: one time axis for all plots
function userView(min, max) {
  if (!(max > min)) return;
  S.view = { min, max };
  if (S.mode === "live" && !S.paused) setPaused(true);
  S.plots.forEach(applyView);
  if (S.mode === "review") scheduleFetch();
}

function currentRange() {
  if (S.mode === "live") {
    const t = S.live.t;
    if (!t.length) return null;
    if (!S.paused || !S.view) {
      // the last 10 s, and an event just after the last sample (a trip ends the stream) stays in view
      const last = t[t.length - 1];
      const ends = S.events.filter((e) => e.t_s !== null && e.t_s > last && e.t_s < last + 1).map((e) => e.t_s);
      const max = Math.max(last, t[0] + 1e-3, ...ends.map((x) => x + 0.05));
      return { min: Math.max(t[0], max - LIVE_SPAN_S), max };
    }
    return S.view;
  }
  if (S.view) return S.view;
  const t = S.data.t;
  return t.length ? { min: t[0], max: Math.max(t[t.length - 1], t[0] + 1e-3) } : null;
}

function applyView(plot) {
  const r = currentRange();
  if (!r || !plot.u) return;
  plot.u.setScale("x", r);
  // what the plot shows, for the reader and for the tests: the data inside the time axis
  const t = S.mode === "live" ? S.live.t : S.data.t;
  const inside = t.filter((x) => x >= r.min && x <= r.max);
  plot.card.dataset.shownFromS = inside.length ? inside[0].toFixed(3) : "";
  plot.card.dataset.shownToS = inside.length ? inside[inside.length - 1].toFixed(3) : "";
  plot.card.dataset.points = String(inside.length);
}

function plotData(plot) {
  const src = S.mode === "live" ? S.live : S.data;
  const main = [src.t, ...plot.channels.map((c) => shown(c, src.ch[c] || src.t.map(() => null)))];
  if (!S.over) return main;
  const chans = plot.channels.filter((c) => c in S.over.ch);
  const over = [S.over.t, ...chans.map((c) => shown(c, S.over.ch[c]))];
  if (!S.over.t.length || !src.t.length) return [src.t, ...main.slice(1), ...chans.map(() => src.t.map(() => null))];
  return uPlot.join([main, over]);
}

function redraw() {
  for (const p of S.plots) {
    if (!p.u) continue;
    p.u.setData(plotData(p), false);
    applyView(p);
  }
}

// ---- PNG export -----------------------------------------------------------------------------------
function exportPng(plot) {
  const src = plot.u.ctx.canvas, dpr = devicePixelRatio, head = 46 * dpr;
  const c = el("canvas");
  c.width = src.width; c.height = src.height + head;
  const ctx = c.getContext("2d");
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, c.width, c.height);
  ctx.fillStyle = "#1d2330"; ctx.font = `bold ${14 * dpr}px sans-serif`;
  ctx.fillText(`${plot.title} · ${sourceName()}`, 8 * dpr, 17 * dpr);
  ctx.font = `${11 * dpr}px sans-serif`;
  let x = 8 * dpr;
  for (const s of plot.u.series.slice(1)) {
    ctx.fillStyle = s.stroke(); ctx.fillRect(x, 28 * dpr, 14 * dpr, 3 * dpr);
    ctx.fillStyle = "#1d2330"; ctx.fillText(s.label, x + 18 * dpr, 33 * dpr);
    x += ctx.measureText(s.label).width + 34 * dpr;
  }
  ctx.drawImage(src, 0, head);
  c.toBlob((blob) => {
    const a = el("a", { href: URL.createObjectURL(blob), download: `${sourceSlug()}_plot${plot.n}.png` });
    document.body.append(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  }, "image/png");
}
const sourceName = () => (S.mode === "live" ? `live run ${S.live.runId ?? "-"}` : `run ${S.runId}`) + (S.over ? ` vs ${S.over.label}` : "");
const sourceSlug = () => (S.mode === "live" ? `live_run${S.live.runId ?? ""}` : `run${S.runId}`);

// ---- live ---------------------------------------------------------------------------------------------
function liveReset(runId) {
  S.live = { runId, running: false, t: [], ch: Object.fromEntries(S.catalog.map((c) => [c.name, []])) };
}

// whether the run the window holds is still going on (at open: later, the status stream says)
async function runGoesOn(runId) {
  try {
    const ctl = (await getJSON("/api/health")).controller || {};
    return ctl.state === "running" && ctl.run_id === runId;
  } catch { return true; }  // not known: told as live, as the stream's next status will correct
}

async function startLive() {
  try {
    const w = await getJSON("/api/telemetry/window");
    if (w.run_id !== null) {
      liveReset(w.run_id);
      S.live.t = w.t_s;
      for (const [k, v] of Object.entries(w.channels)) if (k in S.live.ch) S.live.ch[k] = v;
      S.catalog.forEach((c) => { if (S.live.ch[c.name].length !== w.t_s.length) S.live.ch[c.name] = w.t_s.map(() => null); });
      S.live.running = await runGoesOn(w.run_id);
      refreshLiveEvents();
    }
  } catch (err) { setStatus(`live window: ${err.message}`, true); }
  connect();
  redraw();
  liveStatus();
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/telemetry`);
  S.ws = ws;
  ws.onmessage = (m) => onTelemetry(JSON.parse(m.data));
  ws.onclose = () => { if (S.ws === ws) setTimeout(connect, 1000); };
}

const STATUS_EVENT_REFRESH_MS = [0, 1000, 3000, 7000, 15000];

function onTelemetry(msg) {
  if (msg.kind === "status") {
    // a state change (start, stop, trip): its event is stored just after this message, later on a
    // loaded host, and a page in the background draws no frames that would refresh it meanwhile
    const runId = msg.run_id ?? S.live.runId;
    for (const ms of STATUS_EVENT_REFRESH_MS) setTimeout(() => refreshLiveEvents(runId), ms);
    if (runId === S.live.runId) { S.live.running = msg.state === "running" && msg.run_id === S.live.runId; liveStatus(); }
    return;
  }
  if (msg.kind !== "telemetry" || msg.run_id === null || msg.run_id === undefined) return;
  if (msg.run_id !== S.live.runId) {
    liveReset(msg.run_id);
    if (S.mode === "live") S.events = [];
    refreshRuns();
    refreshLiveEvents(msg.run_id);
  }
  const row = msg; // the web process adds the valve channels (valves open) to each message
  const L = S.live;
  L.running = true;
  if (L.t.length && msg.t_s <= L.t[L.t.length - 1]) return;
  L.t.push(msg.t_s);
  for (const c of S.catalog) L.ch[c.name].push(c.name in row ? row[c.name] : null);
  if (L.t.length > LIVE_KEEP) { L.t.splice(0, L.t.length - LIVE_KEEP); for (const k in L.ch) L.ch[k].splice(0, L.ch[k].length - LIVE_KEEP); }
  S.dirty = true;
}

async function refreshLiveEvents(runId = S.live.runId) {
  if (runId === null || runId === undefined) return;
  try {
    const events = await getJSON(`/api/runs/${runId}/events`);
    if (S.mode === "live") { S.events = events; renderEvents(); }
  } catch { /* the run may not be stored yet */ }
}

const LIVE_REDRAW_MS = 100;  // 10 frames a second is smooth enough and spares the lab PC
function liveTick(now) {
  if (S.mode === "live" && S.dirty && now - (S.lastDraw || 0) >= LIVE_REDRAW_MS) {
    S.dirty = false;
    S.lastDraw = now;
    redraw();
    liveStatus();
  }
  requestAnimationFrame(liveTick);
}

function liveStatus() {
  if (S.mode !== "live") return;
  const t = S.live.t;
  const span = t.length > 1 ? t[t.length - 1] - t[0] : 0;
  setStatus(S.live.runId === null ? "Live: waiting for a run."
    : `Live: run ${S.live.runId}${S.live.running ? "" : " (ended)"}, t = ${fmt(t[t.length - 1] ?? 0, 2)} s, `
      + `${fmt(span, 1)} s of data held${S.paused ? " (paused)" : ""}.`);
  setDownloads(S.live.runId);
}

function setPaused(p) {
  S.paused = p;
  $("pause").textContent = p ? "Resume" : "Pause";
  $("pause").setAttribute("aria-pressed", String(p));
  if (!p) S.view = null;
  redraw();
  liveStatus();
}

// ---- review and comparison ---------------------------------------------------------------------------
async function showRun(runId) {
  S.mode = "review"; S.runId = runId; S.view = null; S.simulation = false; S.over = null;
  $("simulate").setAttribute("aria-pressed", "false");
  $("pause").disabled = true;
  setStatus(`Loading run ${runId}…`);
  try {
    const r = await getJSON(`/api/runs/${runId}/review`);
    S.review = r;
    S.events = r.events;
    setStatus(`Run ${r.id}: ${r.outcome}. ${fmt(r.duration_s, 2)} s recorded (${r.samples} samples), ${r.backend} backend, started ${r.created}.`);
    renderEnergy();
    renderEvents();
    $("config").textContent = r.config_toml;
    setDownloads(runId);
    await fetchWindow();
    if ($("overlay").value) await setOverlayRun(Number($("overlay").value));
  } catch (err) { setStatus(err.message, true); }
}

function maxPoints() {
  const w = Math.max(...S.plots.map((p) => p.u?.bbox.width / devicePixelRatio || 800), 800);
  return Math.min(20000, Math.max(100, Math.round(2 * w)));
}

function windowQuery() {
  const q = new URLSearchParams({ max_points: String(maxPoints()) });
  if (S.view) { q.set("t0", String(Math.max(0, S.view.min))); q.set("t1", String(Math.max(S.view.max, 1e-3))); }
  return q.toString();
}

function scheduleFetch() {
  clearTimeout(S.fetchTimer);
  S.fetchTimer = setTimeout(fetchWindow, 200);
}

async function fetchWindow() {
  if (S.mode !== "review") return;
  const seq = ++S.fetchSeq, q = windowQuery();
  const main = getJSON(`/api/runs/${S.runId}/samples?${q}`);
  const over = S.simulation ? getJSON(`/api/runs/${S.runId}/compare-simulation?${q}`)
    : S.overlayRun !== null ? getJSON(`/api/runs/${S.overlayRun}/samples?${q}`) : null;
  const [d, o] = await Promise.all([main, over]);
  if (seq !== S.fetchSeq) return;  // a newer zoom has been asked for
  S.data = { t: d.t_s, ch: d.channels, decimated: d.decimated };
  const hadOverlay = !!S.over;
  if (o) {
    const w = S.simulation ? o.overlay : o;
    S.over = { label: S.simulation ? "simulation" : `run ${S.overlayRun}`, t: w.t_s, ch: w.channels };
    if (S.simulation) renderComparison(o);
  } else S.over = null;
  if (hadOverlay !== !!S.over) S.plots.forEach(build); else redraw();
  renderInView();
  $("hint").textContent = `${d.decimated ? `Min/max decimated: ${d.samples_in_window} samples shown as ${d.t_s.length} points`
    : `Full resolution: ${d.samples_in_window} samples`} between ${fmt(d.t0_s, 3)} and ${fmt(d.t1_s, 3)} s.`;
}

async function setOverlayRun(id) {
  S.simulation = false;
  $("simulate").setAttribute("aria-pressed", "false");
  S.overlayRun = Number.isFinite(id) && id > 0 ? id : null;
  if (S.mode !== "review") return;
  if (S.overlayRun === null) { S.over = null; S.plots.forEach(build); $("diff-section").hidden = true; renderEnergy(); return; }
  try {
    const cmp = await getJSON(`/api/runs/${S.runId}/compare/${S.overlayRun}`);
    renderComparison(cmp);
    S.plots.forEach((p) => p.u?.destroy());
    await fetchWindow();
    S.plots.forEach(build);
  } catch (err) { setStatus(err.message, true); }
}

async function toggleSimulation() {
  if (S.mode !== "review") { setStatus("Choose a stored run first (Show: run …).", true); return; }
  S.simulation = !S.simulation;
  S.overlayRun = null; $("overlay").value = "";
  $("simulate").setAttribute("aria-pressed", String(S.simulation));
  if (!S.simulation) { S.over = null; S.plots.forEach(build); $("diff-section").hidden = true; renderEnergy(); return; }
  setStatus(`Simulating run ${S.runId}'s configuration…`);
  try {
    await fetchWindow();
    S.plots.forEach(build);
    setStatus(`Run ${S.runId}: ${S.review.outcome}; overlaid with the offline simulation of its configuration.`);
  } catch (err) { setStatus(err.message, true); }
}

// ---- side panel -------------------------------------------------------------------------------------------
function setStatus(text, error = false) { const s = $("status"); s.textContent = text; s.classList.toggle("error", error); }

function setDownloads(runId) {
  const files = { "dl-csv": "data.csv", "dl-mat": "data.mat", "dl-mcap": "data.mcap", "dl-pdf": "report.pdf", "dl-json": "report.json" };
  for (const [id, f] of Object.entries(files)) {
    if (runId === null || runId === undefined) $(id).removeAttribute("href"); else $(id).href = `/api/runs/${runId}/${f}`;
  }
}

function renderEnergy() {
  const rows = S.review?.energy_table || [];
  const box = $("energy");
  box.replaceChildren();
  if (!rows.length) { box.append(el("p", { class: "hint", text: "No energy summary (the run ended before the accounting window)." })); return; }
  const s = S.review.summary;
  const table = el("table", { "aria-label": "Energy per period" },
    el("caption", { text: `Run ${S.review.id}, ${fmt(s.energy.periods, 2)} periods from ${S.review.config.energy.start_s} s${s.partial ? " (recorded part)" : ""}` }),
    el("thead", {}, el("tr", {}, el("th", { text: "" }), el("th", { text: "Muscle 1" }), el("th", { text: "Muscle 2" }), el("th", { text: "Total" }))));
  const body = el("tbody");
  for (const r of rows) body.append(el("tr", {}, el("th", { text: r.label }), el("td", { text: fmt(r.muscle1) }), el("td", { text: fmt(r.muscle2) }), el("td", { text: fmt(r.total) })));
  table.append(body);
  box.append(table);
  if (s.tracking) box.append(el("p", { text: `Tracking error RMS ${fmt(s.tracking.rms_error_deg, 3)} deg, max ${fmt(s.tracking.max_error_deg, 3)} deg; mean p_s ${fmt(s.ps.mean_nm, 2)} Nm.` }));
}

// the differences the server computed, one row per display channel (server/runs/compare.py)
const differenceRows = (d) => (d ? Object.values(d).filter((v) => v && typeof v === "object" && v.channel) : []);

// The differences over the time axis as zoomed (the table's other columns are the whole run's):
// the other curve interpolated at this run's samples in view, recomputed with every zoom and pan.
function renderInView() {
  const head = document.getElementById("in-view-head");
  if (!head || !S.over || !S.data) return;
  const t = S.data.t, o = S.over.t;
  const t0 = S.view ? S.view.min : t[0], t1 = S.view ? S.view.max : t[t.length - 1];
  head.textContent = `RMS in view (${fmt(t0, 2)}–${fmt(t1, 2)} s${S.data.decimated ? ", of the points shown" : ""})`;
  for (const { channel: ch } of differenceRows(S.differences)) {
    const a = S.data.ch[ch], b = S.over.ch[ch];
    let sum = 0, n = 0, worst = 0, j = 0;
    for (let i = 0; a && b && i < t.length; i++) {
      if (t[i] < t0 || t[i] > t1 || a[i] === null) continue;
      while (j + 1 < o.length && o[j + 1] < t[i]) j++;
      if (j + 1 >= o.length || o[j] > t[i] || b[j] === null || b[j + 1] === null) continue;
      const w = o[j + 1] > o[j] ? (t[i] - o[j]) / (o[j + 1] - o[j]) : 0;
      const diff = a[i] - (b[j] + w * (b[j + 1] - b[j]));
      sum += diff * diff; n++; worst = Math.max(worst, Math.abs(diff));
    }
    document.querySelector(`[data-in-view="${ch}"]`).textContent = n ? fmt(Math.sqrt(sum / n), 3) : "–";
    document.querySelector(`[data-in-view-max="${ch}"]`).textContent = n ? fmt(worst, 3) : "–";
  }
}

function renderComparison(c) {
  const sec = $("diff-section"), box = $("differences");
  sec.hidden = false;
  box.replaceChildren();
  const d = c.differences;
  S.differences = d || null;
  if (d) {
    const t = el("table", { "aria-label": "Differences" },
      el("caption", { text: `${c.energy_columns.a} minus ${c.energy_columns.b}, over ${d.ticks_compared} common samples (to ${fmt(d.t_end_s, 2)} s)` }),
      el("thead", {}, el("tr", {}, el("th", { text: "" }), el("th", { text: "RMS" }), el("th", { text: "max |Δ|" }),
        el("th", { text: `RMS from ${fmt(S.review?.config?.energy?.start_s ?? 0, 3)} s` }),
        el("th", { id: "in-view-head", text: "RMS in view" }), el("th", { text: "max |Δ| in view" }))));
    const b = el("tbody");
    for (const r of differenceRows(d)) {
      b.append(el("tr", {}, el("th", { text: r.label }), el("td", { text: fmt(r.rms, 3) }), el("td", { text: fmt(r.max_abs, 3) }),
        el("td", { text: fmt(r.rms_from_start_s, 3) }), el("td", { "data-in-view": r.channel, text: "…" }), el("td", { "data-in-view-max": r.channel, text: "…" })));
    }
    t.append(b);
    box.append(t);
  } else box.append(el("p", { class: "hint", text: "Different sample times: no sample-by-sample difference." }));
  const e = el("table", { "aria-label": "Energy side by side" },
    el("caption", { text: "Per period, totals of both muscles (muscle 1 / muscle 2 in brackets)" }),
    el("thead", {}, el("tr", {}, el("th", { text: "" }), el("th", { text: c.energy_columns.a }), el("th", { text: c.energy_columns.b }), el("th", { text: "Δ" }))));
  const eb = el("tbody");
  const cell = (x) => (x ? `${fmt(x.total)} (${fmt(x.muscle1)} / ${fmt(x.muscle2)})` : "–");
  for (const r of c.energy) eb.append(el("tr", {}, el("th", { text: r.label }), el("td", { text: cell(r.a) }), el("td", { text: cell(r.b) }), el("td", { text: fmt(r.difference_total) })));
  e.append(eb);
  box.append(e);
}

function renderEvents() {
  const list = $("events");
  list.replaceChildren();
  for (const e of S.events) {
    const when = e.t_s === null ? "–" : `${e.estimated ? "≈" : ""}${fmt(e.t_s, 2)} s`;
    // the category names what the time axis marks; "other" would say nothing the text does not
    const label = e.category === "other" ? "" : `${e.category}: `;
    const li = el("li", { class: e.category.replace(" ", "-"), text: `${when} · ${label}${e.text}` });
    if (e.t_s !== null) li.addEventListener("click", () => { const r = currentRange(); const h = r ? (r.max - r.min) / 2 : 1; userView(e.t_s - h, e.t_s + h); });
    list.append(li);
  }
  S.plots.forEach((p) => p.u?.redraw(false, false));
}

async function refreshRuns() {
  try { S.runs = await getJSON("/api/runs?limit=200"); } catch { return; }
  for (const sel of [$("source"), $("overlay")]) {
    const keep = sel.value;
    const first = sel.options[0];
    sel.replaceChildren(first);
    for (const r of S.runs) {
      // what made it: an experiment, a series' run, or a procedure's stored ticks
      const kind = r.kind && r.kind !== "run" ? r.kind.replaceAll("_", " ")
        : r.series ? `series ${r.series.id} run ${r.series.index + 1}` : "experiment";
      sel.append(el("option", { value: String(r.id), text: `run ${r.id} · ${kind} · ${r.status} · ${r.created.slice(0, 19)}` }));
    }
    sel.value = [...sel.options].some((o) => o.value === keep) ? keep : first.value;
  }
}

function resetZoom() {
  S.view = null;
  if (S.mode === "live") setPaused(false); else fetchWindow();
}

function zoom(k) {
  const r = currentRange();
  if (!r) return;
  const mid = (r.min + r.max) / 2, h = (r.max - r.min) / 2 * k;
  userView(mid - h, mid + h);
}
function pan(f) {
  const r = currentRange();
  if (!r) return;
  const d = (r.max - r.min) * f;
  userView(r.min + d, r.max + d);
}

function defaultPlots() {
  const plots = new Map();  // in the catalog's order: angle, muscle 1, muscle 2, torques
  for (const c of S.catalog) if (c.plot) plots.set(c.plot, [...(plots.get(c.plot) || []), c.name]);
  return [...plots].map(([title, channels]) => ({ title, channels }));
}

// ---- start ----------------------------------------------------------------------------------------------------
async function main() {
  S.catalog = await getJSON("/api/channels");
  S.byName = Object.fromEntries(S.catalog.map((c) => [c.name, c]));
  liveReset(null);
  defaultPlots().forEach(addPlot);
  await refreshRuns();
  $("source").addEventListener("change", (ev) => {
    if (ev.target.value === "live") { S.mode = "live"; S.over = null; S.overlayRun = null; $("pause").disabled = false; setPaused(false); S.plots.forEach(build); refreshLiveEvents(); $("diff-section").hidden = true; }
    else showRun(Number(ev.target.value));
  });
  $("overlay").addEventListener("change", (ev) => setOverlayRun(Number(ev.target.value)));
  $("simulate").addEventListener("click", toggleSimulation);
  $("pause").addEventListener("click", () => {
    if (!S.paused) {  // freeze what is on screen, up to the last sample: nothing new appears until Resume
      const r = currentRange(), t = S.live.t;
      if (r) S.view = { min: r.min, max: Math.min(r.max, t.length ? t[t.length - 1] : r.max) };
    }
    setPaused(!S.paused);
  });
  $("zoom-in").addEventListener("click", () => zoom(0.5));
  $("zoom-out").addEventListener("click", () => zoom(2));
  $("pan-left").addEventListener("click", () => pan(-0.25));
  $("pan-right").addEventListener("click", () => pan(0.25));
  $("reset-zoom").addEventListener("click", resetZoom);
  $("add-plot").addEventListener("click", () => addPlot({ title: "Custom", channels: defaultPlots()[0].channels }));
  new ResizeObserver(resizeAll).observe($("plots"));
  const params = new URLSearchParams(location.search);
  if (params.get("run")) {
    $("source").value = params.get("run");
    await showRun(Number(params.get("run")));
  }
  startLive();
  requestAnimationFrame(liveTick);
  // operator actions (gain changes) send no status message: look for new events while live data flows
  setInterval(() => { if (S.mode === "live" && S.live.runId !== null && S.lastDraw > performance.now() - 5000) refreshLiveEvents(); }, 2000);
}

main().catch((err) => setStatus(`workspace: ${err.message}`, true));
