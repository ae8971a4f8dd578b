// The study page: shows a rater their questions (1 | truth | 2), records "1 is better" /
// "similar" / "2 is better" with the time each took, keeps the answers in localStorage (a reload
// resumes) and saves the response file (JSON) as a download. No server: the manifest comes from
// manifest.js beside this file. The assignment and order are computed here exactly as
// cuboidmaps.userstudy.make.rater_questions does (same hash, same PRNG, same steps).
"use strict";

const RESPONSE_FORMAT = "cuboidmaps-study-response";
const RESPONSE_VERSION = 1;
const KEYS = { "1": "left", "ArrowLeft": "left", "2": "similar", "ArrowDown": "similar", "3": "right", "ArrowRight": "right" };

// 32-bit FNV-1a of the UTF-8 bytes of text (make.fnv1a32).
function fnv1a32(text) {
  let h = 0x811c9dc5;
  for (const b of new TextEncoder().encode(text)) {
    h = Math.imul(h ^ b, 0x01000193) >>> 0;
  }
  return h >>> 0;
}

// mulberry32 (make.Mulberry32): returns a function giving floats in [0, 1).
function mulberry32(seed) {
  let a = seed >>> 0;
  return function () {
    a = (a + 0x6d2b79f5) >>> 0;
    let t = Math.imul(a ^ (a >>> 15), 1 | a);
    t = (t + Math.imul(t ^ (t >>> 7), 61 | t)) ^ t;
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
}

function shuffle(rand, items) {
  for (let i = items.length - 1; i > 0; i--) {
    const j = Math.floor(rand() * (i + 1));
    const tmp = items[i]; items[i] = items[j]; items[j] = tmp;
  }
  return items;
}

function roundRobin(pools, n) {
  const out = [], pos = pools.map(() => 0);
  while (out.length < n && pools.some((p, k) => pos[k] < p.length)) {
    pools.forEach((p, k) => {
      if (out.length < n && pos[k] < p.length) { out.push(p[pos[k]]); pos[k] += 1; }
    });
  }
  return out;
}

function raterQuestions(manifest, raterId) {
  const rand = mulberry32(fnv1a32(manifest.study_id + "\n" + raterId));
  const qs = manifest.questions;
  const catchPools = ["identical", "wrong"].map(k => shuffle(rand, qs.filter(q => q.kind === k).map(q => q.id)));
  const pairPools = manifest.difficulties.map(d =>
    shuffle(rand, qs.filter(q => q.kind === "pair" && q.difficulty === d).map(q => q.id)));
  const chosen = roundRobin(catchPools, manifest.catch_per_rater);
  return shuffle(rand, chosen.concat(roundRobin(pairPools, manifest.per_rater - chosen.length)));
}

function fileName(response) {
  return "response-" + response.study_id + "-" + response.rater_id.replace(/[^A-Za-z0-9._-]+/g, "_") + ".json";
}

const study = {
  manifest: window.STUDY_MANIFEST,
  byId: {},
  order: [],
  response: null,
  shownAt: 0,
  storageKey: null,
  fnv1a32, mulberry32, raterQuestions,
};
window.cuboidStudy = study;

function $(id) { return document.getElementById(id); }

function persist() {
  try { localStorage.setItem(study.storageKey, JSON.stringify(study.response)); } catch (e) { /* private mode: the download still works */ }
}

function save() {
  const blob = new Blob([JSON.stringify(study.response, null, 1)], { type: "application/json" });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = fileName(study.response);
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  $("saved-name").textContent = a.download;
}

function showProgress() {
  const done = study.response.answers.length, total = study.order.length;
  $("progress-text").textContent = done < total ? "Question " + (done + 1) + " of " + total : total + " of " + total + " answered";
  $("progress-fill").style.width = (100 * done / total) + "%";
}

function showNext() {
  showProgress();
  const done = study.response.answers.length;
  if (done >= study.order.length) {
    $("question").hidden = true;
    $("done").hidden = false;
    if (!study.response.finished_at) {
      study.response.finished_at = new Date().toISOString();
      persist();
      save();
    }
    return;
  }
  const q = study.byId[study.order[done]];
  $("img-left").src = q.left.image;
  $("img-truth").src = q.truth.image;
  $("img-right").src = q.right.image;
  $("question").hidden = false;
  study.shownAt = performance.now();
}

function answer(choice) {
  const r = study.response;
  if (!r || r.answers.length >= study.order.length || $("question").hidden) return;
  r.answers.push({
    question_id: study.order[r.answers.length],
    choice: choice,
    seconds: Math.round(performance.now() - study.shownAt) / 1000,
    at: new Date().toISOString(),
  });
  persist();
  showNext();
}

function begin(raterId) {
  const m = study.manifest;
  study.storageKey = "cuboidmaps-study:" + m.study_id + ":" + raterId;
  study.order = raterQuestions(m, raterId);
  let saved = null;
  try { saved = JSON.parse(localStorage.getItem(study.storageKey) || "null"); } catch (e) { saved = null; }
  study.response = (saved && saved.study_id === m.study_id && saved.rater_id === raterId) ? saved : {
    format: RESPONSE_FORMAT, version: RESPONSE_VERSION, study_id: m.study_id, rater_id: raterId,
    started_at: new Date().toISOString(), finished_at: null, user_agent: navigator.userAgent, answers: [],
  };
  persist();
  $("start").hidden = true;
  $("rater-label").textContent = "rater " + raterId;
  $("save-button").hidden = false;
  showNext();
}

function init() {
  const m = study.manifest;
  if (!m || !Array.isArray(m.questions)) {
    document.body.textContent = "manifest.js is missing or broken: this folder is not a study made by `cuboidmaps study make`.";
    return;
  }
  m.questions.forEach(q => { study.byId[q.id] = q; });
  document.querySelectorAll(".answers button").forEach(b => b.addEventListener("click", () => answer(b.dataset.choice)));
  document.addEventListener("keydown", e => {
    if (e.target.tagName === "INPUT") return;
    if (KEYS[e.key]) { e.preventDefault(); answer(KEYS[e.key]); }
  });
  $("save-button").addEventListener("click", save);
  const fromUrl = new URLSearchParams(location.search).get("rater");
  if (fromUrl && fromUrl.trim()) {
    begin(fromUrl.trim());
    return;
  }
  $("start").hidden = false;
  const start = () => {
    const id = $("rater-input").value.trim();
    if (!id) { $("start-error").textContent = "Please enter your rater id."; return; }
    begin(id);
  };
  $("start-button").addEventListener("click", start);
  $("rater-input").addEventListener("keydown", e => { if (e.key === "Enter") start(); });
}

init();
