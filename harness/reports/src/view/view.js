// fomo-eval view: fills the episode table from the JSON the page carries and filters it. Only
// DOM calls, no library; text goes in through textContent, never as HTML. The filters live in
// the address's #fragment, so a filtered view can be bookmarked or sent.
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("fomo-data").textContent);
  const byId = (id) => document.getElementById(id);
  const PAGE = 200; // rows drawn at a time: a LIBERO-Plus run has thousands of episodes
  let limit = PAGE;
  const controls = ["suite", "task", "family", "outcome", "failure", "text", "recorded", "disagree"];

  function el(tag, text, cls) {
    const e = document.createElement(tag);
    if (text !== undefined && text !== null) e.textContent = String(text);
    if (cls) e.className = cls;
    return e;
  }

  function fill(select, values) {
    for (const [value, label] of values) {
      const o = el("option", label);
      o.value = value;
      select.appendChild(o);
    }
  }

  function distinct(list) {
    return [...new Set(list.filter((x) => x !== null && x !== undefined))];
  }

  function present(e) {
    return e.runs.filter((r) => r);
  }

  function setUp() {
    const eps = data.episodes;
    fill(byId("f-suite"), distinct(eps.map((e) => e.suite)).map((s) => [s, s]));
    const tasks = new Map();
    for (const e of eps) tasks.set(e.suite + "/" + e.task, e.suite + "/" + e.task + ": " + e.task_name);
    fill(byId("f-task"), [...tasks]);
    const families = distinct(eps.map((e) => e.family));
    fill(byId("f-family"), families.map((f) => [f, f]));
    byId("l-family").hidden = families.length === 0;
    const classes = distinct(eps.flatMap((e) => present(e).map((r) => r.failure))).sort();
    fill(byId("f-failure"), classes.map((c) => [c, c]));
    byId("l-failure").hidden = classes.length === 0;
    byId("l-disagree").hidden = data.runs.length < 2;
    const head = el("tr");
    for (const h of ["suite / task", "trial", families.length ? "family" : null, "instruction"]) {
      if (h) head.appendChild(el("th", h));
    }
    for (const r of data.runs) head.appendChild(el("th", r.label));
    document.querySelector("#episodes thead").appendChild(head);
    readHash();
    for (const c of controls) {
      byId("f-" + c).addEventListener(c === "text" ? "input" : "change", () => {
        limit = PAGE;
        writeHash();
        draw();
      });
    }
    byId("more").addEventListener("click", () => {
      limit += PAGE;
      draw();
    });
    window.addEventListener("hashchange", () => {
      readHash();
      draw();
    });
  }

  function filters() {
    const f = {};
    for (const c of controls) {
      const input = byId("f-" + c);
      f[c] = input.type === "checkbox" ? input.checked : input.value;
    }
    f.text = f.text.trim().toLowerCase();
    return f;
  }

  function readHash() {
    const h = new URLSearchParams(location.hash.slice(1));
    for (const c of controls) {
      const input = byId("f-" + c);
      if (input.type === "checkbox") input.checked = h.get(c) === "1";
      else input.value = h.get(c) || "";
    }
  }

  function writeHash() {
    const h = new URLSearchParams();
    for (const [k, v] of Object.entries(filters())) if (v) h.set(k, v === true ? "1" : v);
    history.replaceState(null, "", "#" + h.toString());
  }

  function matches(e, f) {
    const rs = present(e);
    if (f.suite && e.suite !== f.suite) return false;
    if (f.task && e.suite + "/" + e.task !== f.task) return false;
    if (f.family && e.family !== f.family) return false;
    if (f.outcome && !rs.some((r) => r.outcome === f.outcome)) return false;
    if (f.failure && !rs.some((r) => r.failure === f.failure)) return false;
    if (f.text && !e.instruction.toLowerCase().includes(f.text)) return false;
    if (f.recorded && !rs.some((r) => r.files.length > 0)) return false;
    if (f.disagree && new Set(rs.map((r) => r.outcome)).size < 2) return false;
    return true;
  }

  function runCell(r) {
    const td = el("td");
    if (!r) {
      td.textContent = "not run";
      return td;
    }
    td.appendChild(el("span", r.outcome, r.outcome));
    td.appendChild(document.createTextNode(" " + r.steps + "/" + r.max_steps + " steps, init state " + r.init_state));
    if (r.failure) td.appendChild(el("div", r.failure));
    if (r.error) td.appendChild(el("div", r.error));
    if (r.video) {
      const v = el("video");
      v.controls = true;
      v.preload = "metadata";
      v.width = 224;
      v.src = r.video;
      td.appendChild(v);
    }
    for (const [name, href] of r.files) {
      const a = el("a", name);
      a.href = href;
      td.appendChild(a);
      td.appendChild(document.createTextNode(" "));
    }
    return td;
  }

  function row(e, withFamily) {
    const tr = el("tr");
    const task = el("td", e.suite + "/" + e.task);
    task.title = e.task_name;
    tr.appendChild(task);
    tr.appendChild(el("td", e.trial));
    if (withFamily) tr.appendChild(el("td", e.family ? e.family + (e.difficulty ? " (" + e.difficulty + ")" : "") : "-"));
    tr.appendChild(el("td", e.instruction, "instruction"));
    for (const r of e.runs) tr.appendChild(runCell(r));
    return tr;
  }

  function summary(shown) {
    const parts = data.runs.map((run, k) => {
      const rs = shown.map((e) => e.runs[k]).filter((r) => r);
      const evaluated = rs.filter((r) => r.outcome !== "error");
      const ok = evaluated.filter((r) => r.outcome === "success").length;
      return run.label + ": " + ok + "/" + evaluated.length + " succeeded" + (rs.length > evaluated.length ? " (+" + (rs.length - evaluated.length) + " errors)" : "");
    });
    return shown.length + " of " + data.episodes.length + " episodes shown. " + parts.join("; ") + ".";
  }

  function draw() {
    const f = filters();
    const shown = data.episodes.filter((e) => matches(e, f));
    byId("shown").textContent = summary(shown);
    const body = document.querySelector("#episodes tbody");
    body.replaceChildren();
    const withFamily = data.episodes.some((e) => e.family);
    for (const e of shown.slice(0, limit)) body.appendChild(row(e, withFamily));
    byId("more").hidden = shown.length <= limit;
    byId("more").textContent = "show " + Math.min(PAGE, shown.length - limit) + " more of " + (shown.length - limit);
  }

  setUp();
  draw();
})();
