// Emergency halt, on its own: a classic script with no dependency, loaded before everything else,
// so the HALT button and its key work even if the charts or the rest of the page fail to load.
// The key is F9 (or Pause): keys nobody presses by reflex. Esc does not halt: it closes dialogs,
// and an operator pressing it to dismiss something must not stop the machine by surprise.
// POST /api/halt needs no token (API.md). The dashboard (main.js) listens for the events
//   "halt:request" {record}           at once, on the click or key press
//   "halt:result"  {record, response} when the server confirmed the halt
//   "halt:error"   {record, error}    when it could not be confirmed after the retries
// and may set window.stewartHalt.sendWs to also send {"type": "halt"} on its websocket.
(function () {
  "use strict";
  const RETRIES = 10;          // POST attempts
  const RETRY_MS = 100;        // pause between attempts, ms
  const TIMEOUT_MS = 1000;     // per attempt, ms

  const timings = [];

  async function postOnce() {
    const ctl = new AbortController();
    const timer = setTimeout(() => ctl.abort(), TIMEOUT_MS);
    try {
      const resp = await fetch("/api/halt", { method: "POST", signal: ctl.signal, cache: "no-store" });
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

  async function halt(trigger) {
    const record = { trigger, t_click: performance.now(), ws_sent: false };
    timings.push(record);
    const api = window.stewartHalt;
    if (typeof api.sendWs === "function") {
      try { record.ws_sent = !!api.sendWs(); } catch { record.ws_sent = false; }
    }
    document.dispatchEvent(new CustomEvent("halt:request", { detail: { record } }));
    let lastError = "no answer";
    for (let attempt = 0; attempt < RETRIES; attempt++) {
      try {
        const { status, data } = await postOnce();
        if (status >= 200 && status < 300) {
          record.t_post = performance.now();
          record.attempts = attempt + 1;
          fallbackBanner("HALTED");
          document.dispatchEvent(new CustomEvent("halt:result", { detail: { record, response: data } }));
          return data;
        }
        lastError = `HTTP ${status}: ${data && (data.detail || data.text) || ""}`;
        if (status < 500) break;
      } catch (exc) {
        lastError = exc && exc.message ? exc.message : String(exc);
      }
      await new Promise((r) => setTimeout(r, RETRY_MS));
    }
    record.error = lastError;
    fallbackBanner("HALT NOT CONFIRMED");
    document.dispatchEvent(new CustomEvent("halt:error", { detail: { record, error: lastError } }));
    return null;
  }

  window.stewartHalt = { halt, timings, sendWs: null, keys: ["F9", "Pause"] };

  function wire() {
    const btn = document.getElementById("halt-btn");
    if (btn) btn.addEventListener("click", () => halt("button"));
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
