// baarda browser page: builds the same JSON request a client sends, posts it to the
// endpoint, shows the JSON answer and the HTML quality report (POST /v1/report).
// Plain JS, no framework, no request to any other host.
"use strict";

const POINTS_HELP = (cols) => `Columns ${cols}, one point per line; header line optional; ` +
  "comma, semicolon, tab or space separated; lines starting with # are ignored.";

const MODELS = {
  circle2d: {label: "circle (2-D points)", path: "/v1/fit/circle2d", kind: "points",
             columns: ["x", "y"], ransac: true,
             help: "Geometric circle fit: centre, radius and the circle segment."},
  line2d: {label: "straight line (2-D points)", path: "/v1/fit/line2d", kind: "points",
           columns: ["x", "y"], ransac: true, help: "Line in normal form (φ, d)."},
  ellipse2d: {label: "ellipse (2-D points)", path: "/v1/fit/ellipse2d", kind: "points",
              columns: ["x", "y"], ransac: true, help: "Geometric ellipse fit."},
  plane3d: {label: "plane (3-D points)", path: "/v1/fit/plane3d", kind: "points",
            columns: ["x", "y", "z"], ransac: true, help: "Plane in normal form (n, d)."},
  sphere3d: {label: "sphere (3-D points)", path: "/v1/fit/sphere3d", kind: "points",
             columns: ["x", "y", "z"], ransac: true, help: "Geometric sphere fit."},
  transform2d: {label: "2-D transformation (point pairs)", path: "/v1/fit/transform2d",
                kind: "pairs", columns: ["x", "y", "X", "Y"], ransac: true,
                help: "Source (x, y) fixed, target (X, Y) observed with σ."},
  linear: {label: "linear adjustment (design matrix)", path: "/v1/adjust/linear",
           kind: "linear", ransac: false,
           help: "l = A x + e: each line is one row of A followed by its observation l."},
  expression: {label: "explicit formula l = f(x; p)", path: "/v1/fit/expression",
               kind: "explicit", ransac: false,
               help: "Each line: the error-free variables, then the observation l."},
  network: {label: "geodetic network (JSON)", path: "/v1/adjust/network", kind: "network",
            ransac: false, robust: false,
            help: "Paste a network request: points (fixed or not), observations with their " +
                  "σ; the plan shows the points with their error ellipses."},
};

// the labels that depend on the kind of model: what a line of data is, what σ applies to
const DATA_LABEL = {
  points: "CSV, one point per line", pairs: "CSV, one point pair per line",
  linear: "CSV, one observation per line", explicit: "CSV, one observation per line",
  network: "Network request (JSON: dimension, points, observations)",
};
const SIGMA_LABEL = {
  points: "σ: standard deviation of every observed coordinate",
  pairs: "σ: standard deviation of every target coordinate",
  linear: "σ: standard deviation of every observation",
  explicit: "σ: standard deviation of every observation",
};

const CSV_HELP = {
  points: (m) => POINTS_HELP(m.columns.join(", ")),
  pairs: (m) => POINTS_HELP(m.columns.join(", ")) + " One pair per line.",
  linear: () => "Columns a1, …, au, l (the row of the design matrix, then the observation);" +
    " an optional header names the parameters: intercept,slope,l.",
  explicit: () => "A header naming the variables and the observation, e.g. x,l; then one " +
    "observation per line.",
  network: () => 'A /v1/adjust/network request, e.g. {"dimension": 2, "points": [{"name": ' +
    '"A", "coordinates": [0, 0], "fixed": true}, …], "observations": [{"type": "distance", ' +
    '"from": "A", "to": "B", "value": 100.0, "std": 0.002}, …]}; σ per observation.',
};

const SIGMA_NAMES = new Set(["sigma", "σ", "std", "s"]);
const STRATEGY_KEYS = ["outliers", "robust", "ransac", "variance_components"];

const $ = (id) => document.getElementById(id);
let openapi = null;
let lastJsonUrl = null;

class InputError extends Error {
  constructor(message, field) { super(message); this.field = field || "csv"; }
}

// ---------------------------------------------------------------- CSV
function splitLine(line) {
  if (line.includes(",")) return line.split(",");
  if (line.includes(";")) return line.split(";");
  if (line.includes("\t")) return line.split("\t");
  return line.trim().split(/\s+/);
}

const NUMBER = /^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$/;

/** Rows of numbers and an optional header from CSV text; errors name the line and column. */
function parseCsv(text) {
  const rows = [];
  let header = null;
  let width = null;
  const lines = text.split(/\r\n|\n|\r/);
  lines.forEach((raw, i) => {
    const line = raw.trim();
    if (!line || line.startsWith("#")) return;
    const cells = splitLine(line).map((c) => c.trim());
    const numeric = cells.map((c) => NUMBER.test(c));
    if (!rows.length && header === null && !numeric.every(Boolean)) {
      if (numeric.some(Boolean)) {
        const j = numeric.indexOf(false);
        throw new InputError(`CSV line ${i + 1}, column ${j + 1}: '${cells[j]}' is not a number`);
      }
      header = cells.map((c) => c.replace(/^["']|["']$/g, ""));
      width = cells.length;
      return;
    }
    const j = numeric.indexOf(false);
    if (j >= 0) {
      throw new InputError(`CSV line ${i + 1}, column ${j + 1}: '${cells[j]}' is not a number`);
    }
    if (width === null) width = cells.length;
    if (cells.length !== width) {
      throw new InputError(`CSV line ${i + 1} has ${cells.length} values, expected ${width}` +
                           (header ? " (as in the header)" : " (as in the first line)"));
    }
    rows.push(cells.map(Number));
  });
  if (!rows.length) throw new InputError("the CSV has no data lines");
  return {header, rows};
}

/** Splits off the σ column (named sigma in the header, or the last one if ticked). */
function takeSigmas(csv) {
  let col = -1;
  if (csv.header) col = csv.header.findIndex((h) => SIGMA_NAMES.has(h.toLowerCase()));
  if (col < 0 && $("sigma-column").checked) col = csv.rows[0].length - 1;
  if (col < 0) return {header: csv.header, rows: csv.rows, sigmas: null};
  const drop = (r) => r.filter((_, j) => j !== col);
  return {header: csv.header ? drop(csv.header) : null, rows: csv.rows.map(drop),
          sigmas: csv.rows.map((r) => r[col])};
}

function toCsv(header, rows) {
  const lines = header ? [header.join(",")] : [];
  for (const r of rows) lines.push(r.map(String).join(","));
  return lines.join("\n") + "\n";
}

// ---------------------------------------------------------------- request
function sigmaValue() {
  const text = $("sigma").value.trim();
  if (!text) return null;
  if (!NUMBER.test(text)) throw new InputError(`σ: '${text}' is not a number`, "sigma");
  return Number(text);
}

function covariance(sigmas) {
  if (sigmas) return {sigmas};
  const sigma = sigmaValue();
  return sigma === null ? null : {sigma};
}

function parseStart(text) {
  const out = {};
  for (const part of text.split(/[,;\n]/)) {
    if (!part.trim()) continue;
    const m = part.match(/^\s*([A-Za-z_][A-Za-z0-9_]*)\s*[=:]\s*(\S+)\s*$/);
    if (!m || !NUMBER.test(m[2])) {
      throw new InputError(`start values: '${part.trim()}' is not name=number`, "start");
    }
    out[m[1]] = Number(m[2]);
  }
  if (!Object.keys(out).length) {
    throw new InputError("give every parameter with a start value, e.g. b1=500, b2=0.0001",
                         "start");
  }
  return out;
}

function strategyOptions() {
  const choice = $("outliers").value;
  if (choice === "snooping") return {outliers: "snooping"};
  if (choice === "robust-huber") return {robust: {norm: "huber"}};
  if (choice === "robust-biweight") return {robust: {norm: "biweight"}};
  if (choice === "ransac") return {ransac: {}};
  return {};
}

function extraFields() {
  const text = $("extra").value.trim();
  if (!text) return {};
  let value;
  try {
    value = JSON.parse(text);
  } catch (e) {
    throw new InputError(`more request fields: not valid JSON (${e.message})`, "extra");
  }
  if (value === null || typeof value !== "object" || Array.isArray(value)) {
    throw new InputError("more request fields: give a JSON object", "extra");
  }
  return value;
}

function isObject(v) { return v !== null && typeof v === "object" && !Array.isArray(v); }

function deepMerge(base, extra) {
  const out = {...base};
  for (const [k, v] of Object.entries(extra)) {
    out[k] = isObject(v) && isObject(out[k]) ? deepMerge(out[k], v) : v;
  }
  return out;
}

/** A pasted network request (a JSON object). */
function networkRequest() {
  let value;
  try {
    value = JSON.parse($("csv").value);
  } catch (e) {
    throw new InputError(`network: not valid JSON (${e.message})`);
  }
  if (!isObject(value)) throw new InputError("network: give a JSON object");
  return value;
}

/** The JSON body of the chosen endpoint from the form. */
function buildRequest() {
  const model = MODELS[$("model").value];
  if (model.kind === "network") {
    let body = networkRequest();
    const options = strategyOptions();
    if (Object.keys(options).length) {
      body = {...body, options: deepMerge(isObject(body.options) ? body.options : {}, options)};
    }
    const extra = extraFields();
    for (const [k, v] of Object.entries(extra)) {
      body[k] = k === "options" && isObject(v) && isObject(body[k]) ? deepMerge(body[k], v) : v;
    }
    return {path: model.path, body, title: `baarda: ${model.label}`};
  }
  const csv = takeSigmas(parseCsv($("csv").value));
  const cov = covariance(csv.sigmas);
  const body = {};
  if (model.kind === "points") {
    body.points = csv.rows;
    if (cov) body.covariance = cov;
  } else if (model.kind === "pairs") {
    if (csv.rows[0].length % 2) {
      throw new InputError(`each line needs the source and the target point (x,y,X,Y), got ` +
                           `${csv.rows[0].length} values`);
    }
    body.model = $("kind").value;
    body.source = csv.rows.map((r) => r.slice(0, r.length / 2));
    body.target = csv.rows.map((r) => r.slice(r.length / 2));
    if (cov) body.target_covariance = cov;
  } else if (model.kind === "linear") {
    body.design_matrix = csv.rows.map((r) => r.slice(0, -1));
    body.observations = csv.rows.map((r) => r[r.length - 1]);
    if (csv.header && csv.header.length > 1) body.parameter_names = csv.header.slice(0, -1);
    if (cov) body.covariance = cov;
  } else {
    if (!csv.header) {
      throw new InputError("explicit formula: the CSV needs a header line naming the " +
                           "variables and the observation (e.g. x,l)");
    }
    const formula = $("formula").value.trim();
    if (!formula) throw new InputError("give the formula", "formula");
    body.model = formula;
    body.variables = {};
    csv.header.slice(0, -1).forEach((name, j) => {
      body.variables[name] = csv.rows.map((r) => r[j]);
    });
    body.observations = csv.rows.map((r) => r[r.length - 1]);
    body.start = parseStart($("start").value);
    if (cov) body.covariance = cov;
  }
  const options = strategyOptions();
  if (Object.keys(options).length) body.options = options;
  const extra = extraFields();
  // covariance forms are exclusive: a covariance given in the extra fields replaces ours
  const merged = {...body};
  for (const [k, v] of Object.entries(extra)) {
    merged[k] = k === "options" && isObject(v) && isObject(merged[k]) ? deepMerge(merged[k], v)
      : v;
  }
  return {path: model.path, body: merged, title: `baarda: ${model.label}`};
}

// ---------------------------------------------------------------- examples
async function loadOpenapi() {
  if (openapi) return openapi;
  const r = await fetch("/openapi.json", {headers: {Accept: "application/json"}});
  if (!r.ok) throw new Error(`/openapi.json answered ${r.status}`);
  openapi = await r.json();
  return openapi;
}

function examplesOf(name) {
  const model = MODELS[name];
  const op = openapi && openapi.paths[model.path] && openapi.paths[model.path].post;
  const content = op && op.requestBody && op.requestBody.content["application/json"];
  const all = (content && content.examples) || {};
  return Object.entries(all).filter(([, ex]) => {
    const v = ex.value || {};
    if (model.kind === "explicit") return typeof v.model === "string" && v.variables;
    if (model.kind === "pairs") return Array.isArray(v.source) && v.source.length;
    return true;
  });
}

function fillExamples() {
  const select = $("example");
  select.textContent = "";
  const examples = examplesOf($("model").value);
  for (const [name, ex] of examples) {
    const opt = document.createElement("option");
    opt.value = name;
    opt.textContent = ex.summary ? `${name}: ${ex.summary}` : name;
    select.append(opt);
  }
  select.disabled = $("load-example").disabled = !examples.length;
}

function setSigma(cov) {
  // σ → the σ field; σ per point → a CSV column; other forms stay in the extra fields
  $("sigma").value = "";
  $("sigma-column").checked = false;
  if (!cov) return {sigmas: null, rest: null};
  if (cov.sigma !== undefined && Object.keys(cov).length === 1) {
    $("sigma").value = String(cov.sigma);
    return {sigmas: null, rest: null};
  }
  if (cov.sigmas !== undefined && Object.keys(cov).length === 1) {
    $("sigma-column").checked = true;
    return {sigmas: cov.sigmas, rest: null};
  }
  return {sigmas: null, rest: cov};
}

function withSigmas(header, rows, sigmas) {
  if (!sigmas) return {header, rows};
  return {header: header ? [...header, "sigma"] : null,
          rows: rows.map((r, i) => [...r, sigmas[i]])};
}

/** Puts an OpenAPI example into the form; what the form has no field for goes to "more". */
function applyExample(name, value) {
  const model = MODELS[name];
  const rest = {...value};
  let header = null;
  let rows;
  let sig;
  if (model.kind === "points") {
    rows = rest.points; delete rest.points;
    sig = setSigma(rest.covariance); delete rest.covariance;
    if (sig.rest) rest.covariance = sig.rest;
    header = model.columns;
  } else if (model.kind === "pairs") {
    rows = rest.source.map((s, i) => [...s, ...rest.target[i]]);
    $("kind").value = rest.model || rest.kind || "similarity";
    delete rest.source; delete rest.target; delete rest.model; delete rest.kind;
    sig = setSigma(rest.target_covariance); delete rest.target_covariance;
    if (sig.rest) rest.target_covariance = sig.rest;
    header = model.columns;
  } else if (model.kind === "network") {
    $("outliers").value = rest.options && rest.options.outliers === "snooping" ? "snooping"
      : "none";
    $("sigma").value = "";
    $("extra").value = "";
    $("csv").value = JSON.stringify(value, null, 1);
    return;
  } else if (model.kind === "linear") {
    rows = rest.design_matrix.map((a, i) => [...a, rest.observations[i]]);
    if (rest.parameter_names) header = [...rest.parameter_names, "l"];
    delete rest.design_matrix; delete rest.observations; delete rest.parameter_names;
    sig = setSigma(rest.covariance); delete rest.covariance;
    if (sig.rest) rest.covariance = sig.rest;
  } else {
    const names = Object.keys(rest.variables);
    header = [...names, names.includes("l") ? "obs" : "l"];
    rows = rest.observations.map((l, i) => [...names.map((n) => rest.variables[n][i]), l]);
    $("formula").value = rest.model;
    $("start").value = Object.entries(rest.start || rest.parameters || {})
      .map(([k, v]) => `${k}=${v}`).join(", ");
    delete rest.variables; delete rest.observations; delete rest.model; delete rest.start;
    delete rest.parameters;
    sig = setSigma(rest.covariance); delete rest.covariance;
    if (sig.rest) rest.covariance = sig.rest;
  }
  const t = withSigmas(header, rows, sig.sigmas);
  $("csv").value = toCsv(t.header, t.rows);
  $("outliers").value = "none";
  if (rest.options) {
    const opts = {...rest.options};
    if (opts.outliers === "snooping") { $("outliers").value = "snooping"; delete opts.outliers; }
    if (opts.outliers === "none") delete opts.outliers;
    if (opts.robust && ["huber", "biweight"].includes(opts.robust.norm)) {
      $("outliers").value = `robust-${opts.robust.norm}`;
      const r = {...opts.robust}; delete r.norm;
      if (Object.keys(r).length) opts.robust = r; else delete opts.robust;
    }
    if (opts.ransac) {
      $("outliers").value = "ransac";
      if (!Object.keys(opts.ransac).length) delete opts.ransac;
    }
    if (Object.keys(opts).length) rest.options = opts; else delete rest.options;
  }
  $("extra").value = Object.keys(rest).length ? JSON.stringify(rest) : "";
}

async function loadExample() {
  clearMessages();
  try {
    await loadOpenapi();
    const name = $("model").value;
    const examples = Object.fromEntries(examplesOf(name));
    const ex = examples[$("example").value];
    if (!ex) throw new Error("this model has no example in the OpenAPI document");
    applyExample(name, ex.value);
    setStatus(`example '${$("example").value}' loaded`);
  } catch (e) {
    showError({title: "Cannot load the example", detail: e.message});
  }
}

// ---------------------------------------------------------------- results
function setStatus(text) { $("status").textContent = text; }

function clearMessages() {
  $("error").hidden = true;
  $("error").textContent = "";
}

/** Forgets the previous answer, so an error is never shown next to an old result. */
function clearResults() {
  $("plot-box").hidden = true;
  $("plot").textContent = "";
  $("plot-caption").textContent = "";
  $("verdict").hidden = true;
  $("verdict").textContent = "";
  $("parameters").textContent = "";
  $("json").textContent = "";
  $("json-size").textContent = "";
  $("report").hidden = true;
  $("report").removeAttribute("srcdoc");
  $("report-note").textContent = "Run an estimation to see its quality report.";
}

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  for (const c of children) node.append(c);
  return node;
}

/** A problem+json document (or a local input error) with code, detail and field paths. */
function showError(problem) {
  const box = $("error");
  box.textContent = "";
  const title = problem.title || "Error";
  box.append(el("h3", {}, problem.status ? `${problem.status} ${title}` : title));
  if (problem.code) {
    box.append(el("p", {}, "code: ", el("code", {class: "error-code"}, problem.code)));
  }
  if (problem.detail) box.append(el("p", {class: "error-detail"}, problem.detail));
  const errors = problem.errors || [];
  if (errors.length) {
    const list = el("ul", {class: "error-fields"});
    for (const e of errors) {
      const item = el("li", {}, "field ",
                      el("code", {class: "error-path"}, e.path || "(request body)"));
      if (e.detail && e.detail !== problem.detail) item.append(": ", e.detail);
      list.append(item);
    }
    box.append(list);
  }
  box.hidden = false;
}

function fmt(x) {
  if (x === null || x === undefined) return "—";
  if (typeof x !== "number") return String(x);
  return Math.abs(x) >= 1e-3 && Math.abs(x) < 1e6 ? x.toPrecision(7) : x.toExponential(4);
}

function showVerdict(doc) {
  const box = $("verdict");
  box.textContent = "";
  const summary = doc.summary || {};
  const verdict = summary.verdict || "unknown";
  box.className = `verdict verdict-${verdict}`;
  box.append(el("p", {}, "Verdict: ", el("strong", {id: "verdict-text"}, verdict)));
  const list = el("ul", {});
  for (const m of summary.messages || []) list.append(el("li", {}, m));
  box.append(list);
  const vf = doc.variance_factor;
  if (vf && vf.estimate !== undefined) {
    box.append(el("p", {}, `σ̂0² = ${fmt(vf.estimate)} (redundancy ${vf.redundancy})`));
  }
  box.hidden = false;
}

function showParameters(doc) {
  const box = $("parameters");
  box.textContent = "";
  const p = doc.parameters;
  if (!p || !Array.isArray(p.names)) return;
  const table = el("table", {class: "params"});
  table.append(el("caption", {}, "Estimated parameters (σ: theoretical, σ0² = 1; " +
                                 "σ̂: empirical, scaled by σ̂0²)"));
  const head = el("tr", {});
  for (const h of ["parameter", "value", "σ", "σ̂"]) head.append(el("th", {scope: "col"}, h));
  table.append(el("thead", {}, head));
  const tbody = el("tbody", {});
  p.names.forEach((name, i) => {
    tbody.append(el("tr", {}, el("th", {scope: "row"}, name), el("td", {}, fmt(p.values[i])),
                    el("td", {}, fmt(p.std && p.std[i])),
                    el("td", {}, fmt(p.std_empirical && p.std_empirical[i]))));
  });
  table.append(tbody);
  box.append(table);
}

function showJson(doc) {
  const text = JSON.stringify(doc, null, 2);
  $("json").textContent = text;
  $("json-size").textContent = `(${(text.length / 1024).toFixed(1)} kB)`;
  if (lastJsonUrl) URL.revokeObjectURL(lastJsonUrl);
  lastJsonUrl = URL.createObjectURL(new Blob([text], {type: "application/json"}));
  $("download-json").href = lastJsonUrl;
}

/** The report's picture of the data (points, fitted entity, flagged observations, residual
 * vectors and ellipses) or the network plan, shown on the page itself; the SVG comes from
 * our own /v1/report (text drawn as paths, no script). */
function showPlot(html) {
  const page = new DOMParser().parseFromString(html, "text/html");
  const figure = page.querySelector("#geometry-picture figure, #network-plan figure");
  const svg = figure && figure.querySelector("svg");
  if (!svg) return;
  $("plot").append(document.importNode(svg, true));
  const caption = figure.querySelector("figcaption");
  $("plot-caption").textContent = caption ? caption.textContent : "";
  $("plot-box").hidden = false;
}

async function showReport(doc, request) {
  const frame = $("report");
  const note = $("report-note");
  note.textContent = "Rendering the report…";
  frame.hidden = true;
  try {
    const r = await fetch("/v1/report", {
      method: "POST",
      headers: {"Content-Type": "application/json", Accept: "text/html"},
      body: JSON.stringify({result: doc, request: request.body, title: request.title}),
    });
    if (!r.ok) {
      let problem = {status: r.status, title: "No report"};
      try { problem = await r.json(); } catch (e) { /* not JSON */ }
      note.textContent = `The report could not be rendered (${problem.status || r.status} ` +
        `${problem.code || problem.title || ""}); the JSON below is complete.`;
      return;
    }
    const html = await r.text();
    showPlot(html);
    frame.onload = () => {
      try {
        const d = frame.contentDocument;
        frame.style.height = `${Math.max(400, d.documentElement.scrollHeight + 20)}px`;
      } catch (e) { /* keep the default height */ }
    };
    frame.srcdoc = html;
    frame.hidden = false;
    note.textContent = "";
  } catch (e) {
    note.textContent = `The report could not be fetched (${e.message}).`;
  }
}

async function run(event) {
  event.preventDefault();
  clearMessages();
  let request;
  try {
    request = buildRequest();
  } catch (e) {
    if (!(e instanceof InputError)) throw e;
    showError({title: "Invalid input (not sent)", detail: e.message});
    $(e.field).focus();
    setStatus("");
    return;
  }
  clearResults();
  $("request-url").textContent = `POST ${request.path}`;
  $("request-json").textContent = JSON.stringify(request.body, null, 2);
  $("run").disabled = true;
  setStatus("running…");
  document.body.classList.add("busy");
  try {
    const r = await fetch(request.path, {
      method: "POST",
      headers: {"Content-Type": "application/json", Accept: "application/json"},
      body: JSON.stringify(request.body),
    });
    const type = r.headers.get("content-type") || "";
    const doc = type.includes("json") ? await r.json() : {detail: await r.text()};
    if (!r.ok) {
      showError({status: r.status, title: r.statusText, ...doc});
      setStatus(`failed (${r.status})`);
      return;
    }
    showVerdict(doc);
    showParameters(doc);
    showJson(doc);
    setStatus("done");
    await showReport(doc, request);
  } catch (e) {
    showError({title: "The request failed", detail: e.message});
    setStatus("");
  } finally {
    $("run").disabled = false;
    document.body.classList.remove("busy");
  }
}

// ---------------------------------------------------------------- wiring
let previousKind = null;

function onModelChange() {
  const name = $("model").value;
  const model = MODELS[name];
  $("model-help").textContent = model.help;
  $("csv-help").textContent = CSV_HELP[model.kind](model);
  $("csv-label").textContent = DATA_LABEL[model.kind];
  $("csv").placeholder = model.columns ? model.columns.join(",") + "\n…" : "";
  $("kind-row").hidden = model.kind !== "pairs";
  $("formula-row").hidden = model.kind !== "explicit";
  const network = model.kind === "network";
  $("csv-file-row").hidden = network;
  $("uncertainty").hidden = network;               // σ per observation in the network JSON
  if (!network) $("sigma-label").textContent = SIGMA_LABEL[model.kind];
  // another kind of data: the old data, file name and results would not fit the new model
  if (previousKind !== null && previousKind !== model.kind) {
    $("csv").value = "";
    $("extra").value = "";
    clearResults();
    clearMessages();
  }
  $("csv-file").value = "";
  previousKind = model.kind;
  for (const [value, allowed] of [["ransac", model.ransac],
                                  ["robust-huber", model.robust !== false],
                                  ["robust-biweight", model.robust !== false]]) {
    $("outliers").querySelector(`option[value=${value}]`).disabled = !allowed;
    if (!allowed && $("outliers").value === value) $("outliers").value = "none";
  }
  fillExamples();
}

function onOutliersChange() {
  // a strategy chosen here replaces one left in the extra fields (at most one per request)
  let extra;
  try { extra = extraFields(); } catch (e) { return; }
  if (!isObject(extra.options)) return;
  const chosen = Object.keys(strategyOptions());
  for (const k of STRATEGY_KEYS) if (!chosen.includes(k)) delete extra.options[k];
  if (!Object.keys(extra.options).length) delete extra.options;
  $("extra").value = Object.keys(extra).length ? JSON.stringify(extra) : "";
}

function readFile() {
  const file = $("csv-file").files[0];
  if (!file) return;
  const reader = new FileReader();
  reader.onload = () => {
    $("csv").value = reader.result;
    setStatus(`read ${file.name}`);
  };
  reader.onerror = () => showError({title: "Cannot read the file", detail: file.name});
  reader.readAsText(file);
}

async function copyJson() {
  try {
    await navigator.clipboard.writeText($("json").textContent);
    setStatus("JSON copied");
  } catch (e) {
    setStatus("copy not allowed by the browser");
  }
}

function init() {
  const select = $("model");
  for (const [name, m] of Object.entries(MODELS)) {
    select.append(el("option", {value: name}, `${name}: ${m.label}`));
  }
  select.value = "circle2d";
  select.addEventListener("change", onModelChange);
  $("outliers").addEventListener("change", onOutliersChange);
  $("load-example").addEventListener("click", loadExample);
  $("csv-file").addEventListener("change", readFile);
  $("copy-json").addEventListener("click", copyJson);
  $("form").addEventListener("submit", run);
  onModelChange();
  loadOpenapi().then(fillExamples).catch((e) => {
    showError({title: "Cannot read /openapi.json", detail: e.message});
  }).finally(() => { document.body.dataset.ready = "true"; });
}

document.addEventListener("DOMContentLoaded", init);
