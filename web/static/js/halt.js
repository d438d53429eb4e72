// Emergency halt, on its own: a classic script with no dependency, loaded before everything else,
// so the HALT button and its key work even if the charts or the rest of the page fail to load.
// The key is F9 (or Pause): keys nobody presses by reflex. Esc does not halt: it closes dialogs,
// and an operator pressing it to dismiss something must not stop the machine by surprise.
// POST /api/halt needs no token (docs/API.md). Each halt goes at once to the console's halt port (a
// listener of its own, answering whatever the main server is doing; its port comes from
// GET /api/config, console.halt_port), to POST /api/halt on the main port, and to the websocket;
// the first answer confirms it. The dashboard (main.js) listens for the events
//   "halt:request" {record}           at once, on the click or key press
//   "halt:result"  {record, response} when the console confirmed the halt (record.via: which way)
//   "halt:error"   {record, error}    when no way could confirm it after the retries
// and may set window.stewartHalt.sendWs to also send {"type": "halt"} on its websocket.
(function () {
  "use strict";
  const RETRIES = 10;          // POST attempts
  const RETRY_MS = 100;        // pause between attempts, ms
  const TIMEOUT_MS = 1000;     // per attempt, ms

  const CONFIG_RETRY_MS = 2000; // until the halt port's number is known
  const timings = [];

  // The halt port, on the host this page came from (so it works under any of the console's names).
  function haltPortUrl(port) {
    if (!Number.isInteger(port) || port <= 0 || port > 65535) return null;
    return `http://${location.hostname}:${port}/api/halt`;
  }

  async function learnHaltPort() {
    try {
      const resp = await fetch("/api/config", { cache: "no-store" });
      if (resp.ok) {
        const cfg = await resp.json();
        window.stewartHalt.haltUrl = haltPortUrl(cfg && cfg.console && cfg.console.halt_port);
        return;
      }
    } catch { /* the main port is busy or down: try again later */ }
    setTimeout(learnHaltPort, CONFIG_RETRY_MS);
  }

  async function postOnce(url) {
    const ctl = new AbortController();
    const timer = setTimeout(() => ctl.abort(), TIMEOUT_MS);
    try {
      const resp = await fetch(url, { method: "POST", signal: ctl.signal, cache: "no-store" });
      const text = await resp.text();
      let data = null;
      try { data = text ? JSON.parse(text) : null; } catch { data = { text }; }
      return { status: resp.status, data };
    } finally {
      clearTimeout(timer);
    }
  }

  function fallbackBanner(text) {
    // Only when the dashboard itself did not load: say what the server answered.
    if (window.dashboard) return;
    const label = document.getElementById("state-label");
    if (label) label.textContent = text;
  }

  // POST to one URL until it answers 2xx (resolves {data, attempts}) or gives up (rejects).
  async function postUntil(url, done) {
    let lastError = "no answer";
    for (let attempt = 0; attempt < RETRIES && !done.value; attempt++) {
      try {
        const { status, data } = await postOnce(url);
        if (status >= 200 && status < 300) return { data, attempts: attempt + 1 };
        lastError = `HTTP ${status}: ${data && (data.detail || data.text) || ""}`;
        if (status < 500) break;
      } catch (exc) {
        lastError = exc && exc.message ? exc.message : String(exc);
      }
      await new Promise((r) => setTimeout(r, RETRY_MS));
    }
    throw new Error(lastError);
  }

  async function halt(trigger) {
    const record = { trigger, t_click: performance.now(), ws_sent: false };
    timings.push(record);
    const api = window.stewartHalt;
    const done = { value: false };
    const ways = [postUntil("/api/halt", done).then((r) => ({ ...r, via: "rest" }))];
    if (api.haltUrl) ways.unshift(postUntil(api.haltUrl, done).then((r) => ({ ...r, via: "halt port" })));
    if (typeof api.sendWs === "function") {
      try { record.ws_sent = !!api.sendWs(); } catch { record.ws_sent = false; }
    }
    document.dispatchEvent(new CustomEvent("halt:request", { detail: { record } }));
    try {
      const first = await Promise.any(ways);
      done.value = true;
      record.t_post = performance.now();
      record.attempts = first.attempts;
      record.via = first.via;
      fallbackBanner("HALTED");
      document.dispatchEvent(new CustomEvent("halt:result", { detail: { record, response: first.data } }));
      return first.data;
    } catch (all) {
      const lastError = (all && all.errors ? all.errors : [all]).map((e) => (e && e.message) || String(e)).join("; ");
      record.error = lastError;
      fallbackBanner("HALT NOT CONFIRMED");
      document.dispatchEvent(new CustomEvent("halt:error", { detail: { record, error: lastError } }));
      return null;
    }
  }

  window.stewartHalt = { halt, timings, sendWs: null, haltUrl: null, keys: ["F9", "Pause"] };
  learnHaltPort();

  // The button halts on the press, as an emergency stop does, not on the release a click waits
  // for: a pointer's press (a mouse's main button, a touch, a pen); the click that follows it is the
  // same halt, not sent again. A click with no pointer press (detail 0: the keyboard's Enter or
  // Space on the focused button, an assistive tool) halts too.
  function wire() {
    const btn = document.getElementById("halt-btn");
    if (!btn) return;
    btn.addEventListener("pointerdown", (ev) => {
      if (ev.pointerType !== "mouse" || ev.button === 0) halt("button");
    });
    btn.addEventListener("click", (ev) => { if (ev.detail === 0) halt("button"); });
  }
  // Capture phase on the window, so no focused control can swallow the key.
  const HALT_KEYS = new Set(["F9", "Pause"]);
  window.addEventListener("keydown", (ev) => {
    if (HALT_KEYS.has(ev.key) && !ev.repeat) {
      ev.preventDefault();
      halt("key");
    }
  }, true);
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", wire);
  else wire();
})();
