// The embedded viser 3D view: an iframe drawn only while the operator wants it, its box is in
// sight and the tab is visible; otherwise no iframe at all (nothing rendered, nothing sent to it).

import { request } from "./api.js";
import { $, el } from "./format.js";

const VIEWER_KEY = "stewart-console.viewer";   // "on" | "off": the operator's choice, kept
// Device pixel ratio the view draws at when the browser renders 3D on the CPU (viser's
// `fixedDpr` URL parameter): a quarter of the pixels, a quarter of the work.
const SOFTWARE_DPR = 0.5;
// Out of sight (or the tab hidden) this long, the iframe is dropped: a quick scroll past keeps it.
const HIDE_GRACE_MS = 2000;
// The other name of the loopback host: the view on it is another site than this page.
const OTHER_LOOPBACK = { "127.0.0.1": "localhost", localhost: "127.0.0.1" };

let viewerUrl = null;
let software = undefined;    // the software renderer's name, null for a GPU (undefined: not looked yet)
let inSight = false;
let hideTimer = null;

/** The WebGL renderer's name when it is a software one (no GPU), else null. */
function softwareRenderer() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return "no WebGL";
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    gl.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software rasterizer|basic render/i.test(name) ? name : null;
  } catch {
    return null;
  }
}

/**
 * The URL the iframe loads. On loopback the view is addressed by the loopback host's other name
 * (127.0.0.1 ↔ localhost): another site than this page, so the browser renders it in a process of
 * its own (site isolation) and its WebGL never holds up this page's main thread, where HALT and the
 * telemetry run. On a CPU renderer it draws at SOFTWARE_DPR.
 */
export function frameUrl(url, pageHost, softwareName) {
  const u = new URL(url);
  const other = OTHER_LOOPBACK[pageHost];
  if (other && u.hostname === pageHost) u.hostname = other;
  if (softwareName) u.searchParams.set("fixedDpr", String(SOFTWARE_DPR));
  return u.toString();
}

function wanted() {
  let choice = null;
  try { choice = localStorage.getItem(VIEWER_KEY); } catch { /* no storage: the default */ }
  return choice !== "off";
}

function hint(text) {
  return el("div", { class: "hint", id: "viewer-msg", "data-testid": "viewer-msg", text });
}

function renderViewer() {
  const box = $("viewer-box");
  const toggle = $("viewer-toggle");
  if (!viewerUrl) return;
  if (software === undefined) software = softwareRenderer();
  const on = wanted();
  const draw = on && inSight && !document.hidden;
  toggle.hidden = false;
  $("viewer-link").hidden = false;
  $("viewer-link").href = viewerUrl;
  $("viewer-note").textContent = software ? `(3D rendered on the CPU: drawn at ${SOFTWARE_DPR}× resolution)` : "";
  $("viewer-note").title = software ? `WebGL renderer: ${software}` : "";
  if (draw) {
    clearTimeout(hideTimer);
    hideTimer = null;
    if (!box.querySelector("iframe")) {
      box.replaceChildren(el("iframe", { src: frameUrl(viewerUrl, location.hostname, software),
        title: "viser 3D view", "data-testid": "viewer-iframe" }));
      box.dataset.drawn = "true";
    }
  } else if (on && box.querySelector("iframe")) {
    if (hideTimer === null) hideTimer = setTimeout(() => { hideTimer = null; dropFrame(); }, HIDE_GRACE_MS);
  } else {
    dropFrame();
  }
  toggle.textContent = on ? "pause" : "show";
  toggle.title = on ? "stop drawing the 3D view here" : "draw the 3D view here";
  box.dataset.shown = String(on);
}

function dropFrame() {
  const box = $("viewer-box");
  const on = wanted();
  if (on && inSight && !document.hidden) return;
  box.replaceChildren(hint(on
    ? "Not drawn while out of sight or while this tab is hidden: it costs nothing then."
    : "Paused. Press “show” to draw it here, or open it in a new tab."));
  box.dataset.drawn = "false";
}

/** --top-h: the sticky header's height, which the view's box leaves free below it. */
function trackHeader() {
  const top = $("top");
  if (!top) return;
  const set = () => document.documentElement.style.setProperty("--top-h", `${Math.ceil(top.getBoundingClientRect().height)}px`);
  new ResizeObserver(set).observe(top);
  set();
}

export async function loadViewer() {
  trackHeader();
  $("viewer-toggle").addEventListener("click", () => {
    try { localStorage.setItem(VIEWER_KEY, wanted() ? "off" : "on"); } catch { /* this page only */ }
    renderViewer();
  });
  new IntersectionObserver((entries) => {
    inSight = entries[entries.length - 1].isIntersecting;
    renderViewer();
  }).observe($("viewer-box"));
  document.addEventListener("visibilitychange", renderViewer);
  try {
    const v = await request("GET", "/api/viewer");
    if (v && typeof v.url === "string") {
      viewerUrl = v.url;
      renderViewer();
    } else {
      $("viewer-msg").textContent = "The 3D view is not running on this console.";
    }
  } catch (exc) {
    $("viewer-msg").textContent = `3D view unavailable: ${exc.message}`;
  }
}
