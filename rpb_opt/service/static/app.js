// rpb-opt dashboard: plain JavaScript over the v1 API (bearer token kept in sessionStorage).
"use strict";

const $ = (sel) => document.querySelector(sel);
let timer = null;
let plotKey = null;
let asksKey = null;  // the asks last drawn: redrawn only when they change, so that an open
                     // tell form keeps what was typed while the page polls
let asksSeq = 0, asksDrawn = 0;  // a slow answer never overwrites a newer one
let tellOpen = null; // {ask, row}: the open tell form's table row
let askJob = null;   // {sid, url}: the asynchronous ask this page is following

function token() { return sessionStorage.getItem("rpbToken"); }

async function api(path, opts = {}) {
  const headers = Object.assign({ Authorization: "Bearer " + token() }, opts.headers || {});
  const r = await fetch(path, Object.assign({}, opts, { headers }));
  if (r.status === 401) { sessionStorage.removeItem("rpbToken"); route(); throw new Error("401"); }
  if (!r.ok) {
    let msg = r.statusText;
    try { msg = (await r.json()).error; } catch (e) { /* not JSON */ }
    const err = new Error(msg);
    err.status = r.status;
    throw err;
  }
  return opts.raw ? r : r.json();
}

function fmt(v) {
  if (v === null || v === undefined) return "-";
  if (typeof v === "number") {
    if (v !== 0 && Math.abs(v) < 1e-3) return v.toExponential(4);
    return Number(v.toPrecision(5)).toString();
  }
  return String(v);
}

function cell(tr, text) { const td = document.createElement("td"); td.textContent = text; tr.appendChild(td); return td; }

function show(id) {
  for (const v of document.querySelectorAll(".view")) v.hidden = v.id !== id;
}

async function route() {
  if (timer) { clearTimeout(timer); timer = null; }
  if (!token()) { show("view-login"); $("#who").textContent = ""; return; }
  try {
    const me = await api("/v1/whoami");
    $("#who").textContent = me.name + (me.admin ? " (admin)" : "");
  } catch (e) { return; }
  const m = location.hash.match(/^#\/study\/([0-9a-f]+)/);
  if (!m || (askJob && askJob.sid !== m[1])) askJobEnd();  // it runs on; the page stops following it
  if (m) {
    plotKey = null; asksKey = null; tellOpen = null;
    show("view-study");
    for (const id of ["#export-result", "#ask-result", "#ask-error", "#rig-message"]) $(id).textContent = "";
    studyView(m[1]);
  }
  else { show("view-list"); listView(); }
}

async function listView() {
  const res = await api("/v1/studies");
  const tb = $("#study-list tbody");
  tb.innerHTML = "";
  for (const s of res.studies) {
    const tr = document.createElement("tr");
    tr.dataset.id = s.id;
    const a = document.createElement("a");
    a.href = "#/study/" + s.id; a.textContent = s.id;
    cell(tr, "").appendChild(a);
    cell(tr, s.name); cell(tr, s.owner);
    cell(tr, s.status).className = "status";
    cell(tr, s.phase || "-");
    cell(tr, new Date(s.created_at * 1000).toLocaleString());
    tb.appendChild(tr);
  }
  $("#list-empty").hidden = res.studies.length > 0;
  if (location.hash === "" || location.hash === "#/") timer = setTimeout(listView, 2000);
}

function progressView(s) {
  const div = $("#progress");
  div.innerHTML = "";
  for (const [ph, p] of Object.entries(s.progress)) {
    const done = p.complete + p.failed;
    const row = document.createElement("div");
    row.className = "phase"; row.id = "progress-" + ph;
    const lab = document.createElement("span"); lab.textContent = ph; row.appendChild(lab);
    const bar = document.createElement("div"); bar.className = "bar";
    const fill = document.createElement("div");
    fill.style.width = (p.total ? Math.min(100, 100 * done / p.total) : (done ? 100 : 0)) + "%";
    bar.appendChild(fill); row.appendChild(bar);
    const txt = document.createElement("b"); txt.className = "count";
    txt.textContent = " " + done + (p.total ? " / " + p.total : "") + " trials";
    row.appendChild(txt);
    div.appendChild(row);
  }
}

function bestView(s) {
  const tb = $("#best-table tbody"); tb.innerHTML = "";
  for (const [name, b] of Object.entries(s.best || {})) {
    const tr = document.createElement("tr");
    cell(tr, name); cell(tr, b.direction);
    const o = b.overall;
    cell(tr, o ? fmt(o.metrics[name]) : "-").className = "best-value";
    cell(tr, o ? o.number : "-");
    cell(tr, o ? Object.entries(o.params).map(([k, v]) => k + "=" + fmt(v)).join(", ") : "-");
    tb.appendChild(tr);
  }
}

async function paretoView(id) {
  const p = await api("/v1/studies/" + id + "/pareto");
  const th = $("#pareto-table thead"), tb = $("#pareto-table tbody");
  th.innerHTML = ""; tb.innerHTML = "";
  const hr = document.createElement("tr");
  const params = p.trials.length ? Object.keys(p.trials[0].params) : [];
  for (const h of ["trial"].concat(p.objectives, params)) { const t = document.createElement("th"); t.textContent = h; hr.appendChild(t); }
  th.appendChild(hr);
  for (const t of p.trials) {
    const tr = document.createElement("tr");
    cell(tr, t.number);
    for (const o of p.objectives) cell(tr, fmt(t.metrics[o]));
    for (const k of params) cell(tr, fmt(t.params[k]));
    tb.appendChild(tr);
  }
}

async function plotsView(id, key) {
  if (key === plotKey) return;
  plotKey = key;
  const res = await api("/v1/studies/" + id + "/plots");
  const div = $("#plots");
  const figs = [];
  for (const name of res.plots) {
    const r = await api("/v1/studies/" + id + "/plots/" + name, { raw: true });
    const url = URL.createObjectURL(await r.blob());
    const fig = document.createElement("figure");
    const img = document.createElement("img");
    img.src = url; img.alt = name; img.id = "plot-" + name;
    const cap = document.createElement("figcaption"); cap.textContent = name;
    fig.appendChild(img); fig.appendChild(cap); figs.push(fig);
  }
  div.innerHTML = "";
  for (const f of figs) div.appendChild(f);
}

function sobolView(s) {
  const tb = $("#sobol-table tbody"); tb.innerHTML = "";
  const sens = s.sensitivity;
  if (!sens || !sens.indices) return;
  for (const [obj, ind] of Object.entries(sens.indices)) {
    sens.parameters.forEach((p, i) => {
      const tr = document.createElement("tr");
      cell(tr, obj); cell(tr, p); cell(tr, fmt(ind.first_order[i])); cell(tr, fmt(ind.total_order[i]));
      tb.appendChild(tr);
    });
  }
}

function toldAt(t) {
  return new Date(t * 1000).toISOString().slice(0, 19).replace("T", " ") + " UTC";
}

async function measureView(id) {
  const res = await api("/v1/studies/" + id + "/measurements");
  const tb = $("#measure-table tbody"); tb.innerHTML = "";
  for (const m of res.measurements) {
    for (const [k, v] of Object.entries(m.metrics)) {
      const tr = document.createElement("tr");
      cell(tr, m.trial !== null ? m.trial : "ask " + m.ask); cell(tr, k); cell(tr, fmt(v.predicted)); cell(tr, fmt(v.measured));
      cell(tr, fmt(v.uncertainty)); cell(tr, fmt(v.error)); cell(tr, fmt(v.z)); cell(tr, m.notes || "");
      cell(tr, m.told_by + ", " + toldAt(m.created_at));  // tells of a repeated run told apart
      tb.appendChild(tr);
    }
  }
  $("#measure-empty").hidden = res.measurements.length > 0;
}

function askMetrics(a, s) {
  // the metrics an asked set is shown (and told) with, in the study's order
  const told = a.measurement ? a.measurement.metrics : {};
  return s.metrics.filter((k) => (a.predicted && k in a.predicted) || k in told);
}

async function asksView(id, s, force = false) {
  // one row per asked set and metric: the model's prediction (and the corrected value of a
  // new set) while pending; after a tell the measurement and its error beside them
  const seq = ++asksSeq;
  const res = await api("/v1/studies/" + id + "/asks");
  if (seq < asksDrawn) return;
  asksDrawn = seq;
  const key = JSON.stringify([s.metrics, res.asks]);
  if (key === asksKey && !force) return;
  asksKey = key;
  const focused = document.activeElement;
  const tb = $("#asks-table tbody"); tb.innerHTML = "";
  let reopen = null, toldMeanwhile = null;
  for (const a of res.asks) {
    const told = a.measurement ? a.measurement.metrics : {};
    const names = askMetrics(a, s);
    names.forEach((k, i) => {
      const tr = document.createElement("tr");
      tr.dataset.ask = a.ask; tr.dataset.metric = k; tr.className = "ask-" + a.status;
      cell(tr, i === 0 ? a.ask : "");
      cell(tr, i === 0 ? (a.trial !== null ? "trial " + a.trial : "new") : "");
      cell(tr, i === 0 ? a.status : "").className = "ask-status";
      cell(tr, i === 0 && a.params ? Object.entries(a.params).map(([p, v]) => p + "=" + fmt(v)).join(", ") : "");
      cell(tr, k);
      cell(tr, fmt(a.predicted ? a.predicted[k] : null));
      const c = a.corrected && a.corrected[k];
      cell(tr, c ? fmt(c.value) + " \u00b1 " + fmt(c.std) : "-");
      const m = told[k];
      cell(tr, fmt(m ? m.measured : null)); cell(tr, fmt(m ? m.error : null)); cell(tr, fmt(m ? m.z : null));
      const act = cell(tr, "");
      if (i === 0) {
        // a told set is told again for a repeat run: the latest measurement is the one shown
        const again = a.status === "told";
        const b = document.createElement("button");
        b.type = "button"; b.className = "tell-button"; b.id = "tell-button-" + a.ask;
        b.textContent = again ? "Tell again" : "Tell";
        b.setAttribute("aria-label", again
          ? "Tell another measurement of ask " + a.ask + " (a repeat run; the latest is shown)"
          : "Tell the rig's measurement of ask " + a.ask);
        b.setAttribute("aria-controls", "tell-form-" + a.ask);
        b.addEventListener("click", () => openTell(id, a, names));
        act.appendChild(b);
      }
      tb.appendChild(tr);
    });
    if (tellOpen && tellOpen.ask === a.ask && names.length) {
      // the same form element back under its set: what was typed stays; a pending set told
      // meanwhile (another page, `remote tell`) closes it, as a tell now adds a repeat
      if (tellOpen.status === a.status) { tb.appendChild(tellOpen.row); reopen = tellOpen; }
      else toldMeanwhile = a.ask;
    }
  }
  tellOpen = reopen;
  if (toldMeanwhile !== null) {
    $("#rig-message").textContent = "ask " + toldMeanwhile + " was told meanwhile: its form is closed (Tell again adds a repeat run)";
  }
  for (const b of tb.querySelectorAll(".tell-button")) {
    b.setAttribute("aria-expanded", String(tellOpen !== null && b.id === "tell-button-" + tellOpen.ask));
  }
  // focus stays where it was: on the form put back, or on the redrawn button of the same id
  const again = focused && (document.contains(focused) ? focused : focused.id && document.getElementById(focused.id));
  if (again && again !== document.activeElement) again.focus();
  $("#asks-empty").hidden = res.asks.length > 0;
}

// -- rig in the loop: ask and tell from the page ---------------------------------------------
const NUMBER = /^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$/;

class FieldError extends Error {
  constructor(input, message) { super(message); this.input = input; }
}

function errorLine(e) {
  // one line: the HTTP status and the server's message (or why there was no answer)
  const msg = String(e.message || e).replace(/\s+/g, " ").trim();
  return e.status ? "HTTP " + e.status + ": " + msg : "no answer from the server: " + msg;
}

function fieldName(input) {
  const lab = document.querySelector('label[for="' + input.id + '"]');
  return lab ? lab.textContent.trim() : input.name;
}

function typedNumber(input, what) {
  // a decimal number as typed (2.1e-6); null when left empty
  const t = input.value.trim();
  if (t === "") return null;
  if (!NUMBER.test(t) || !Number.isFinite(Number(t))) {
    throw new FieldError(input, what + ' = "' + input.value + '": not a number (e.g. 0.5 or 2.1e-6)');
  }
  return Number(t);
}

function formNumber(input) {
  // an <input type=number>: the browser gives "" for what is no number
  if (input.validity.badInput) throw new FieldError(input, fieldName(input) + ": not a number");
  if (input.value.trim() === "") throw new FieldError(input, fieldName(input) + ": missing");
  return Number(input.value);
}

function askBody() {
  const nIn = $("#ask-n");
  const n = formNumber(nIn);
  if (!Number.isInteger(n) || n < 1 || n > 20) {
    throw new FieldError(nIn, fieldName(nIn) + " = " + nIn.value + ": a whole number from 1 to 20");
  }
  const body = { n, source: $("#ask-source").value };
  if (body.source === "new") {
    // the ranges are the API's (its 422 names the field and the bound)
    body.exploration = formNumber($("#ask-exploration"));
    body.budget = formNumber($("#ask-budget"));
    body.wait = false;  // an ask job: its progress shown, cancellable
  }
  return body;
}

function markInvalid(form, input) {
  for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  if (input) { input.setAttribute("aria-invalid", "true"); input.focus(); }
}

async function askSubmit(ev) {
  ev.preventDefault();
  if (askJob) return;  // one ask job at a time from the page
  const id = location.hash.split("/")[2];
  const form = $("#ask-form"), out = $("#ask-error"), status = $("#ask-result"), button = $("#ask-button");
  out.textContent = ""; status.textContent = "";
  let body;
  try { body = askBody(); }
  catch (e) { out.textContent = e.message; markInvalid(form, e.input); return; }
  markInvalid(form, null);
  button.disabled = true;
  status.textContent = "asking for " + body.n + " set(s)...";
  try {
    const res = await api("/v1/studies/" + id + "/ask", {
      method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
    if (res.job !== undefined) { askJobFollow(id, res); return; }  // the button stays disabled
    await studyView(id);
    status.textContent = askedLine(res);
  } catch (e) {
    status.textContent = "";
    out.textContent = "Ask refused: " + errorLine(e);
  } finally { if (!askJob) button.disabled = false; }
}

function askedLine(res) {
  const ids = res.proposals.map((p) => p.ask).filter((a) => a !== undefined);
  return res.proposals.length === 0 ? "no new set found (nothing feasible and unseen)"
    : res.proposals.length + " set(s) asked" + (ids.length ? ": ask " + ids.join(", ") : "");
}

// -- an ask for new sets runs as a job: its model evaluations shown, a Cancel button --------
function askJobShow(st) {
  const bar = $("#ask-progress");
  bar.max = st.budget; bar.value = Math.min(st.evaluations, st.budget);
  $("#ask-progress-text").textContent = st.evaluations + " / " + st.budget + " model evaluations";
}

function askJobEnd() {
  const focused = $("#ask-job").contains(document.activeElement);
  askJob = null;
  $("#ask-job").hidden = true;
  $("#ask-button").disabled = false; $("#ask-cancel").removeAttribute("aria-disabled");
  if (focused) $("#ask-button").focus();  // not lost with the hidden Cancel button
}

async function askJobFollow(sid, st) {
  // one poll chain per job, every 0.5 s, until it is done, cancelled or failed
  const job = { sid, url: st.status_url };
  askJob = job;
  askJobShow(st);
  $("#ask-job").dataset.job = st.job;
  $("#ask-job").hidden = false;
  let misses = 0;  // polls in a row without an answer
  while (askJob === job) {
    await new Promise((ok) => setTimeout(ok, 500));
    if (askJob !== job) return;
    try { st = await api(job.url); misses = 0; }
    catch (e) {
      if (askJob !== job) return;
      if (!e.status && ++misses < 5) continue;  // the network, not the server's refusal
      askJobEnd();
      $("#ask-result").textContent = "";
      $("#ask-error").textContent = "Ask lost: " + errorLine(e);
      return;
    }
    if (askJob !== job) return;
    askJobShow(st);
    if (st.status === "running") continue;
    const status = $("#ask-result");
    if (st.status === "done") {
      await studyView(sid);
      if (askJob !== job) return;
      status.textContent = askedLine(st.result);
    } else if (st.status === "cancelled") {
      status.textContent = "Ask cancelled after " + st.evaluations + " of " + st.budget +
        " model evaluations: nothing stored";
    } else {
      status.textContent = "";
      $("#ask-error").textContent = "Ask failed: " + (st.error || st.status);
    }
    askJobEnd();
  }
}

async function askCancel() {
  // the search stops after its current batch of model evaluations; the poll shows it
  // (aria-disabled, not disabled, while it is sent: a disabled button would drop the focus)
  const job = askJob;
  if (!job || job.cancelling) return;
  job.cancelling = true;
  $("#ask-cancel").setAttribute("aria-disabled", "true");
  $("#ask-result").textContent = "cancelling...";
  try { await api(job.url, { method: "DELETE" }); }
  catch (e) {
    if (askJob !== job || e.status === 409) return;  // finished meanwhile: the poll says how
    $("#ask-error").textContent = "Cancel refused: " + errorLine(e);
    job.cancelling = false;
    $("#ask-cancel").removeAttribute("aria-disabled");
  }
}

function labelled(parent, id, text, input) {
  const lab = document.createElement("label");
  lab.htmlFor = id; lab.textContent = text; input.id = id;
  parent.appendChild(lab); parent.appendChild(input);
  return input;
}

function textInput(name, size, placeholder) {
  const i = document.createElement("input");
  i.type = "text"; i.name = name; i.size = size; i.autocomplete = "off";
  if (placeholder) i.placeholder = placeholder;
  return i;
}

function openTell(id, a, names) {
  if (tellOpen && tellOpen.ask === a.ask) { tellOpen.row.querySelector("input").focus(); return; }
  if (tellOpen) tellOpen.row.remove();
  const row = document.createElement("tr");
  row.className = "tell-row"; row.dataset.tellFor = a.ask;
  const td = document.createElement("td"); td.colSpan = 11; row.appendChild(td);
  const form = document.createElement("form");
  form.id = "tell-form-" + a.ask; form.className = "tell-form"; form.noValidate = true;
  const fs = document.createElement("fieldset"); form.appendChild(fs);
  const leg = document.createElement("legend");
  leg.textContent = (a.status === "told" ? "Another rig measurement of ask " : "Rig measurement of ask ") + a.ask +
    (a.trial !== null ? " (trial " + a.trial + ")" : " (new set)");
  fs.appendChild(leg);
  const inputs = [];
  for (const k of names) {
    const line = document.createElement("div"); line.className = "tell-metric";
    const p = a.predicted ? a.predicted[k] : null;
    const last = a.measurement && a.measurement.metrics[k];
    const hint = [p === null || p === undefined ? "" : "predicted " + fmt(p), last ? "last " + fmt(last.measured) : ""];
    const v = labelled(line, "tell-" + a.ask + "-" + k, k + " measured",
                       textInput(k, last ? 28 : 14, hint.filter((x) => x).join(", ")));
    v.inputMode = "decimal";
    const u = labelled(line, "tell-" + a.ask + "-" + k + "-u", k + " uncertainty (std, optional)",
                       textInput(k + "-u", 12, ""));
    u.inputMode = "decimal";
    inputs.push([k, v, u]);
    fs.appendChild(line);
  }
  const extra = document.createElement("div"); extra.className = "tell-metric";
  const notes = labelled(extra, "tell-" + a.ask + "-notes", "notes (optional)", textInput("notes", 40, "run, operator, conditions"));
  notes.maxLength = 10000;
  const pkg = labelled(extra, "tell-" + a.ask + "-package", "package id (optional)", textInput("package_id", 20, "export id"));
  pkg.maxLength = 100;
  fs.appendChild(extra);
  const send = document.createElement("button"); send.type = "submit"; send.textContent = "Send measurement";
  send.id = "tell-send-" + a.ask;
  const cancel = document.createElement("button"); cancel.type = "button"; cancel.textContent = "Cancel";
  cancel.id = "tell-cancel-" + a.ask;
  fs.appendChild(send); fs.appendChild(cancel);
  const err = document.createElement("p");
  err.className = "error tell-error"; err.id = "tell-error-" + a.ask; err.setAttribute("role", "alert");
  form.appendChild(err);
  td.appendChild(form);
  const close = () => {
    row.remove(); tellOpen = null;
    const b = document.getElementById("tell-button-" + a.ask);
    if (b) { b.setAttribute("aria-expanded", "false"); b.focus(); }
  };
  cancel.addEventListener("click", close);
  form.addEventListener("keydown", (ev) => { if (ev.key === "Escape") close(); });
  form.addEventListener("submit", (ev) => tellSubmit(ev, id, a, inputs, notes, pkg, form, err, send));
  // under the set's last row
  const rows = document.querySelectorAll('#asks-table tbody tr[data-ask="' + a.ask + '"]');
  rows[rows.length - 1].after(row);
  tellOpen = { ask: a.ask, status: a.status, row };
  document.getElementById("tell-button-" + a.ask).setAttribute("aria-expanded", "true");
  inputs[0][1].focus();
}

function tellBody(inputs, notes, pkg) {
  const body = { metrics: {}, uncertainty: {} };
  for (const [k, v, u] of inputs) {
    const value = typedNumber(v, fieldName(v));
    const unc = typedNumber(u, fieldName(u));
    if (value === null && unc !== null) throw new FieldError(v, fieldName(v) + ": missing (an uncertainty is given)");
    if (value !== null) body.metrics[k] = value;
    if (unc !== null) body.uncertainty[k] = unc;
  }
  if (Object.keys(body.metrics).length === 0) throw new FieldError(inputs[0][1], "give at least one measured value");
  if (notes.value.trim()) body.notes = notes.value.trim();
  if (pkg.value.trim()) body.package_id = pkg.value.trim();
  return body;
}

async function tellSubmit(ev, id, a, inputs, notes, pkg, form, err, send) {
  ev.preventDefault();
  err.textContent = "";
  let body;
  try { body = tellBody(inputs, notes, pkg); }
  catch (e) { err.textContent = e.message; markInvalid(form, e.input); return; }
  markInvalid(form, null);
  send.disabled = true;
  try {
    // a new set's tell path, or its trial's for a set re-ranked from the study's trials
    await api(a.tell, { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
  } catch (e) {
    err.textContent = "Tell refused: " + errorLine(e);
    send.disabled = false;
    return;
  }
  if (tellOpen && tellOpen.row.contains(form)) { tellOpen.row.remove(); tellOpen = null; }
  $("#rig-message").textContent = "ask " + a.ask + " told: " + Object.keys(body.metrics).join(", ");
  $("#rig-message").focus();
  await studyView(id);
}

async function studyView(id) {
  let s;
  try { s = await api("/v1/studies/" + id); }
  catch (e) { $("#study-title").textContent = e.message; return; }
  $("#study-title").textContent = s.name + " (" + s.id + ", owner " + s.owner + ")";
  $("#study-status").textContent = s.status;
  $("#study-phase").textContent = s.phase ? "phase: " + s.phase : "";
  $("#study-error").textContent = s.error || "";
  $("#study-failed").textContent = s.failed || 0;
  $("#study-reasons").textContent = Object.entries(s.failure_reasons || {}).map(([k, v]) => v + " x " + k).join("; ");
  progressView(s); bestView(s); sobolView(s);
  const n = Object.values(s.progress).reduce((a, p) => a + p.complete + p.failed, 0);
  await paretoView(id);
  await measureView(id);
  await asksView(id, s);
  await plotsView(id, n + "-" + s.status + "-" + s.measured);
  // one poll chain: a refresh after an ask or a tell replaces the pending poll
  if (timer) { clearTimeout(timer); timer = null; }
  if (!["complete", "failed", "cancelled"].includes(s.status) && location.hash.includes(id)) {
    timer = setTimeout(() => studyView(id), 1500);
  }
}

async function exportBest() {
  const id = location.hash.split("/")[2];
  const out = $("#export-result");
  out.textContent = "exporting...";
  out.className = "";
  const n = $("#export-trial").value.trim();
  const body = JSON.stringify(n === "" ? {} : { trial: Number(n) });
  try {
    const res = await api("/v1/studies/" + id + "/export", { method: "POST", headers: { "content-type": "application/json" }, body });
    const r = await api(res.download, { raw: true });
    const url = URL.createObjectURL(await r.blob());
    out.textContent = "trial " + res.trial + ", sha256 " + res.checksum.slice(0, 16) + "... ";
    const a = document.createElement("a");
    a.href = url; a.download = "rpb-opt-export-" + res.id + ".tar.gz"; a.id = "export-link";
    a.textContent = "download " + a.download;
    out.appendChild(a);
  } catch (e) { out.textContent = e.message; out.className = "error"; }
}

$("#login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  sessionStorage.setItem("rpbToken", $("#login-token").value.trim());
  const r = await fetch("/v1/whoami", { headers: { Authorization: "Bearer " + token() } });
  if (!r.ok) { sessionStorage.removeItem("rpbToken"); $("#login-error").textContent = (await r.json()).error; return; }
  $("#login-error").textContent = "";
  route();
});
$("#export-button").addEventListener("click", exportBest);
$("#ask-form").addEventListener("submit", askSubmit);
$("#ask-cancel").addEventListener("click", askCancel);
$("#ask-source").addEventListener("change", () => {
  // exploration and the evaluation budget steer the search for new sets only
  const fresh = $("#ask-source").value === "new";
  $("#ask-exploration").disabled = !fresh; $("#ask-budget").disabled = !fresh;
});
window.addEventListener("hashchange", route);
route();
