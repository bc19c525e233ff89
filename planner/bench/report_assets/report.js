// The report's viewer (planner/bench/report.py writes the data it reads).
//
// #index-data: {title, note, policies: [{name, title}], terms: [{key, label, lower_better}],
//   episodes: [{pair, protocol, seed, initial, source, ap: [[AP n=2, AP n=3] per policy]}]}.
// #episode-<i>: the scene of episode i, parsed when it is opened: cloud / obstacles / region /
//   views as flat [x, y, z, ...] mm; affordance, target (C*, 0/1), region_seen (0/1) per point;
//   terms: key -> [R] (null: not scored); choice: [P][2] views (-1: none); names: [P];
//   grasps: view -> {glyph: flat [6 points x 3] mm per grasp, score, label, seen};
//   executed (only where the folder has executed grasps): {glyph, policy, n, rank, frontend,
//   outcome (an index into #index-data's outcome_classes: [{label, colour}]), score}, per grasp.
// window.reportFirstDrawn: when the first 3D scene was drawn (ms since navigation start);
// window.reportReady: when its plots were too. Then #report-scene gets data-episode = i.
"use strict";

const INDEX = JSON.parse(document.getElementById("index-data").textContent);
const POLICIES = INDEX.policies;
const COLUMNS = [
  {label: "#", value: (e, i) => i},
  {label: "pair", value: (e) => e.pair, text: true},
  {label: "protocol", value: (e) => e.protocol, text: true},
  {label: "seed", value: (e) => e.seed},
  {label: "initial view", value: (e) => e.initial},
].concat(POLICIES.flatMap((p, k) => [2, 3].map((n, j) => ({
  label: `n=${n}`, group: p.name, title: p.title, value: (e) => e.ap[k][j], ap: true}))));
const state = {open: -1, sort: 0, down: false, term: INDEX.terms[0].key, graspPolicy: null};
const records = new Map();

function record(i) {
  if (!records.has(i)) {
    records.set(i, JSON.parse(document.getElementById(`episode-${i}`).textContent));
  }
  return records.get(i);
}

function fmt(v, fixed) {
  if (v === null || v === undefined) return "–";
  return typeof v === "number" && (fixed || !Number.isInteger(v)) ? v.toFixed(3) : String(v);
}

function option(select, value, label) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = label;
  select.appendChild(o);
}

// ---- index -------------------------------------------------------------------------------

function buildIndex() {
  const head = document.querySelector("#index thead");
  const top = head.insertRow(), bottom = head.insertRow();
  COLUMNS.forEach((c, k) => {
    if (!c.group) {
      const th = document.createElement("th");
      th.rowSpan = 2;
      th.textContent = c.label;
      th.dataset.column = k;
      top.appendChild(th);
    } else {
      if (c.label === "n=2") {
        const th = document.createElement("th");
        th.colSpan = 2;
        th.textContent = c.group;
        th.title = `${c.title}: AP with both contacts seen, after n views`;
        top.appendChild(th);
      }
      const th = document.createElement("th");
      th.textContent = c.label;
      th.dataset.column = k;
      bottom.appendChild(th);
    }
  });
  head.addEventListener("click", (ev) => {
    const k = ev.target.dataset.column;
    if (k === undefined) return;
    state.down = Number(k) === state.sort ? !state.down : COLUMNS[k].ap === true;
    state.sort = Number(k);
    fillIndex();
  });
  for (const [id, key] of [["filter-pair", "pair"], ["filter-protocol", "protocol"]]) {
    const select = document.getElementById(id);
    option(select, "", "all");
    [...new Set(INDEX.episodes.map((e) => e[key]))].sort().forEach((v) => option(select, v, v));
    select.addEventListener("change", fillIndex);
  }
  document.querySelector("#index tbody").addEventListener("click", (ev) => {
    const tr = ev.target.closest("tr");
    if (tr) openEpisode(Number(tr.dataset.episode));
  });
  fillIndex();
}

function fillIndex() {
  const pair = document.getElementById("filter-pair").value;
  const protocol = document.getElementById("filter-protocol").value;
  const column = COLUMNS[state.sort];
  const key = (i) => column.value(INDEX.episodes[i], i);
  const shown = INDEX.episodes.map((e, i) => i).filter((i) =>
    (!pair || INDEX.episodes[i].pair === pair) &&
    (!protocol || INDEX.episodes[i].protocol === protocol));
  shown.sort((a, b) => {
    const x = key(a), y = key(b);
    if (x === y) return a - b;
    if (x === null) return 1;
    if (y === null) return -1;
    return (x < y ? -1 : 1) * (state.down ? -1 : 1);
  });
  document.querySelectorAll("#index th").forEach((th) => {
    th.classList.toggle("sorted-up", Number(th.dataset.column) === state.sort && !state.down);
    th.classList.toggle("sorted-down", Number(th.dataset.column) === state.sort && state.down);
  });
  const body = document.querySelector("#index tbody");
  body.replaceChildren();
  for (const i of shown) {
    const e = INDEX.episodes[i];
    const tr = body.insertRow();
    tr.dataset.episode = i;
    tr.classList.toggle("open", i === state.open);
    const best = Math.max(...e.ap.map((a) => a[0] ?? -1));
    COLUMNS.forEach((c) => {
      const v = c.value(e, i), td = tr.insertCell();
      td.textContent = fmt(v, c.ap);
      if (c.text) td.className = "text";
      if (c.ap && v !== null) {
        td.style.background = `hsl(140, 55%, ${97 - 40 * v}%)`;
        if (c.label === "n=2" && v === best) td.classList.add("best");
      }
    });
  }
  document.getElementById("count").textContent =
    `${shown.length} of ${INDEX.episodes.length} episodes`;
}

// ---- scene -------------------------------------------------------------------------------

function xyz(flat, keep) {
  const x = [], y = [], z = [];
  for (let i = 0; i < flat.length / 3; i++) {
    if (keep && !keep(i)) continue;
    x.push(flat[3 * i]); y.push(flat[3 * i + 1]); z.push(flat[3 * i + 2]);
  }
  return {x, y, z};
}

function termInfo(key) {
  return INDEX.terms.find((t) => t.key === key);
}

// A string shown as text in plotly's labels, which read a limited HTML (<a href>, <b>, entities):
// every &, < and > becomes an entity, so a policy or pair name is never markup.
function plain(s) {
  return String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
}
window.plain = plain;

function chosenBy(rec) {
  const by = new Map([[rec.initial, ["initial view"]]]);
  rec.names.forEach((name, p) => {
    const v = rec.choice[p][0];
    if (v >= 0 && name !== "initial") by.set(v, (by.get(v) || []).concat(plain(name)));
  });
  return by;
}

function viewHover(rec, r, by) {
  const lines = [`view ${r}` + (by.has(r) ? `: ${by.get(r).join(", ")}` : "")];
  for (const t of INDEX.terms) lines.push(`${t.label}: ${fmt(rec.terms[t.key][r])}`);
  return lines.join("<br>");
}

function glyphLines(g, keep) {
  const x = [], y = [], z = [], c = [];
  // Per grasp: tip, base, base, tip as one polyline, then palm to wrist.
  for (let k = 0; k < g.score.length; k++) {
    if (keep && !keep(k)) continue;
    for (const part of [[0, 1, 2, 3], [4, 5]]) {
      for (const j of part) {
        const o = 18 * k + 3 * j;
        x.push(g.glyph[o]); y.push(g.glyph[o + 1]); z.push(g.glyph[o + 2]); c.push(g.score[k]);
      }
      // A gap between polylines; its colour must be a number all the same.
      x.push(null); y.push(null); z.push(null); c.push(g.score[k]);
    }
  }
  return {x, y, z, c};
}

// Grey where the field is 0, so that the task-relevant points stand out in orange to red.
const AFFORDANCE = [[0, "#c8c8c8"], [0.5, "#fd8d3c"], [1, "#bd0026"]];

function sceneTraces(rec) {
  const traces = [];
  const cloud = xyz(rec.cloud);
  traces.push({type: "scatter3d", mode: "markers", name: "initial cloud (affordance)", ...cloud,
    marker: {size: 2, color: rec.affordance, colorscale: AFFORDANCE, cmin: 0, cmax: 1,
      colorbar: {title: {text: "affordance"}, x: -0.02, len: 0.45, thickness: 10}},
    hoverinfo: "skip"});
  const target = xyz(rec.cloud, (i) => rec.target[i] === 1);
  traces.push({type: "scatter3d", mode: "markers", ...target, hoverinfo: "skip",
    name: `target cluster C* (${target.x.length} shown)`,
    marker: {size: 3.5, symbol: "circle-open", color: "#1f77b4"}});
  traces.push({type: "scatter3d", mode: "markers", ...xyz(rec.region), hoverinfo: "skip",
    name: "task region (green: seen first, purple: hidden)",
    marker: {size: 2.5, symbol: "square",
      color: rec.region_seen.map((s) => (s ? "#2ca02c" : "#9467bd"))}});
  if (rec.obstacles.length) {
    traces.push({type: "scatter3d", mode: "markers", name: "obstacles", ...xyz(rec.obstacles),
      hoverinfo: "skip", marker: {size: 1.5, color: "#8c8c8c"}});
  }
  const term = termInfo(state.term), values = rec.terms[state.term], by = chosenBy(rec);
  const scored = (r) => values[r] !== null;
  const views = xyz(rec.views, scored), idle = xyz(rec.views, (r) => !scored(r));
  const ids = [...values.keys()];
  traces.push({type: "scatter3d", mode: "markers", name: `views: ${term.label}`, ...views,
    text: ids.filter(scored).map((r) => viewHover(rec, r, by)), hoverinfo: "text",
    marker: {size: 5, symbol: "diamond", color: values.filter((v) => v !== null),
      colorscale: "Viridis", reversescale: term.lower_better,
      colorbar: {title: {text: term.label.replace(/(.{18}\S*) /g, "$1<br>")}, x: 1.0,
        len: 0.45, y: 0.75, thickness: 10}}});
  if (idle.x.length) {
    traces.push({type: "scatter3d", mode: "markers", ...idle,
      name: "views without a value (not scored; L_elev straight above)",
      text: ids.filter((r) => !scored(r)).map((r) => viewHover(rec, r, by)),
      hoverinfo: "text", marker: {size: 3, symbol: "diamond", color: "#bbbbbb"}});
  }
  const marked = [...by.keys()].sort((a, b) => a - b);
  traces.push({type: "scatter3d", mode: "markers+text", name: "chosen views",
    ...xyz(rec.views, (r) => by.has(r)), text: marked.map((r) => `${r}: ${by.get(r).join(", ")}`),
    textfont: {size: 10},
    hovertext: marked.map((r) => viewHover(rec, r, by)), hoverinfo: "text",
    marker: {size: 8, symbol: "diamond-open", color: "#000"}});
  const p = state.graspPolicy, view = rec.choice[p][0], g = rec.grasps[String(view)];
  if (g && g.score.length) {
    const outlines = [[1, "#00b000", "seen"], [0, "#ff9900", "a contact unseen"]];
    for (const [seen, colour, what] of outlines) {
      const outline = glyphLines(g, (k) => g.label[k] === 1 && g.seen[k] === seen);
      if (outline.x.length) {
        traces.push({type: "scatter3d", mode: "lines", name: `task-correct (${what})`,
          x: outline.x, y: outline.y, z: outline.z, hoverinfo: "skip",
          line: {width: 5, color: colour}});
      }
    }
    const lines = glyphLines(g);
    const lo = Math.min(...g.score), hi = Math.max(...g.score);
    const name = `${g.score.length} grasps of view ${view} (${plain(rec.names[p])}), by score`;
    // Plotly cannot draw a legend swatch of per-vertex colours: a one-point stand-in shows it.
    traces.push({type: "scatter3d", mode: "lines", name, legendgroup: "grasps", x: [lines.x[0]],
      y: [lines.y[0]], z: [lines.z[0]], hoverinfo: "skip", line: {width: 4, color: "#4a7fc0"}});
    traces.push({type: "scatter3d", mode: "lines", x: lines.x, y: lines.y, z: lines.z, name,
      legendgroup: "grasps", showlegend: false, hoverinfo: "skip",
      line: {width: 2.5, color: lines.c, colorscale: "Blues", cmin: lo,
        cmax: hi > lo ? hi : lo + 1e-6,
        colorbar: {title: {text: "grasp score"}, x: 1.0, y: 0.25, len: 0.45, thickness: 10}}});
  }
  traces.push(...executedTraces(rec, p));
  return traces;
}

// The chosen policy's executed grasps, one trace (and legend entry) per outcome class.
function executedTraces(rec, p) {
  const ex = rec.executed, traces = [];
  if (!ex || !INDEX.outcome_classes) return traces;
  INDEX.outcome_classes.forEach((cls, c) => {
    const keep = (k) => ex.policy[k] === p && ex.outcome[k] === c;
    const lines = glyphLines(ex, keep), text = [];
    let count = 0;
    for (let k = 0; k < ex.score.length; k++) {
      if (!keep(k)) continue;
      count++;
      const score = ex.score[k] === null ? "" : `, score ${fmt(ex.score[k])}`;
      // Eight vertices per glyph (glyphLines: two polylines and their gaps).
      const line = `${ex.frontend[k]}, n = ${ex.n[k]}, grasp ${ex.rank[k]}: ${cls.label}${score}`;
      for (let j = 0; j < 8; j++) text.push(line);
    }
    if (count) {
      traces.push({type: "scatter3d", mode: "lines", x: lines.x, y: lines.y, z: lines.z, text,
        name: `executed (${plain(rec.names[p])}): ${cls.label} (${count})`, hoverinfo: "text",
        line: {width: 6, color: cls.colour}});
    }
  });
  return traces;
}

function sceneLayout(i, rec) {
  // A cube centred on the object, so that the scene turns about it; the views fit inside.
  const half = 20 + Math.max(...rec.views.map(Math.abs));
  // Close enough that most of the object fills the scene (the box is 1 wide in eye units).
  const extent = rec.cloud.map(Math.abs).sort((a, b) => a - b)[Math.floor(0.9 * rec.cloud.length)];
  const eye = Math.min(1.25, Math.max(0.25, 3.5 * (extent || half) / half));
  // Few ticks: gl3d triangulates every label, a cost on a software-rendered first draw.
  const axis = (t) => ({title: {text: t}, range: [-half, half], nticks: 4,
    showbackground: false, zeroline: false});
  return {margin: {l: 0, r: 0, t: 0, b: 0}, uirevision: i, showlegend: true,
    legend: {orientation: "h", y: 0, x: 0, font: {size: 10}, bgcolor: "rgba(255,255,255,0.7)"},
    scene: {aspectmode: "cube", xaxis: axis("x (mm)"), yaxis: axis("y (mm)"),
      zaxis: axis("z (mm)"), camera: {eye: {x: eye, y: eye, z: 0.75 * eye}}}};
}

// ---- per-view plots ----------------------------------------------------------------------

function plotTraces(rec) {
  const r = [...rec.terms.ap_gt_both.keys()];
  const line = (key, axis, dash) => ({type: "scatter", mode: "lines+markers", x: r,
    y: rec.terms[key], name: termInfo(key).label, xaxis: "x", yaxis: axis,
    line: {width: 1.5, dash}, marker: {size: 4}, connectgaps: false});
  // L_elev is +inf straight above the centroid, and large near it: clipped for display.
  const elev = rec.terms.elev.map((v) => (v === null ? null : Math.min(v, 3)));
  return [line("ap_gt_both", "y"), line("ap_gt", "y", "dot"), line("ap", "y", "dash"),
    line("orient", "y2"), line("occ", "y2", "dot"),
    {...line("elev", "y2", "dash"), y: elev, name: "Affordance-VP L_elev (clipped at 3)"},
    line("total", "y2"), line("rear", "y3"), line("unknown", "y3", "dot")];
}

function plotLayout(rec) {
  const by = chosenBy(rec), shapes = [], annotations = [];
  for (const [v, names] of by) {
    shapes.push({type: "line", xref: "x", yref: "paper", x0: v, x1: v, y0: 0, y1: 1,
      line: {width: 1, color: names[0] === "initial view" ? "#999" : "#444", dash: "dot"}});
    annotations.push({x: v, y: 1, xref: "x", yref: "paper", text: names.join("<br>"),
      showarrow: false, yanchor: "bottom", font: {size: 9}, textangle: -60});
  }
  return {margin: {l: 40, r: 10, t: 70, b: 10}, showlegend: true, shapes, annotations,
    legend: {font: {size: 9}, orientation: "h", y: -0.12},
    grid: {rows: 3, columns: 1, pattern: "independent", roworder: "top to bottom"},
    xaxis: {title: {text: "recorded view"}, anchor: "y3"},
    yaxis: {title: {text: "AP"}, domain: [0.7, 1]},
    yaxis2: {title: {text: "Aff.-VP terms"}, domain: [0.36, 0.64]},
    yaxis3: {title: {text: "Task-NBV gains"}, domain: [0, 0.3]}};
}

// ---- episode -----------------------------------------------------------------------------

const CONFIG = {displaylogo: false, responsive: true, modeBarButtonsToRemove: ["toImage"]};

function draw(i) {
  const rec = record(i);
  const scene = document.getElementById("report-scene");
  return Plotly.react(scene, sceneTraces(rec), sceneLayout(i, rec), CONFIG).then(() => {
    if (window.reportFirstDrawn === undefined) window.reportFirstDrawn = performance.now();
    return Plotly.react("report-plots", plotTraces(rec), plotLayout(rec), CONFIG);
  }).then(() => {
    scene.dataset.episode = i;
    if (window.reportReady === undefined) window.reportReady = performance.now();
  });
}

function openEpisode(i) {
  const e = INDEX.episodes[i], rec = record(i);
  state.open = i;
  document.querySelectorAll("#index tbody tr").forEach((tr) =>
    tr.classList.toggle("open", Number(tr.dataset.episode) === i));
  document.getElementById("episode-title").textContent =
    `episode ${i}: ${e.pair}, ${e.protocol}, seed ${e.seed}, initial view ${e.initial}` +
    ` (${rec.cloud_points} cloud points, ${rec.cloud.length / 3} shown)`;
  const select = document.getElementById("grasp-policy");
  const previous = state.graspPolicy === null ? "affordance_vp" : rec.names[state.graspPolicy];
  select.replaceChildren();
  rec.names.forEach((n, p) => option(select, p, `${n} (view ${rec.choice[p][0]})`));
  state.graspPolicy = Math.max(0, rec.names.indexOf(previous));
  select.value = state.graspPolicy;
  history.replaceState(null, "", `#episode=${i}`);
  return draw(i);
}

function start() {
  document.getElementById("title").textContent = INDEX.title;
  document.getElementById("note").textContent = INDEX.note;
  const term = document.getElementById("term");
  INDEX.terms.forEach((t) => option(term, t.key, t.label));
  term.addEventListener("change", () => { state.term = term.value; draw(state.open); });
  document.getElementById("grasp-policy").addEventListener("change", (ev) => {
    state.graspPolicy = Number(ev.target.value);
    draw(state.open);
  });
  buildIndex();
  const asked = Number((location.hash.match(/episode=(\d+)/) || [])[1]);
  openEpisode(asked >= 0 && asked < INDEX.episodes.length ? asked : 0);
}

start();
