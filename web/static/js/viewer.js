// The embedded viser 3D view: shown in an iframe or paused (no iframe: nothing rendered).

import { request } from "./api.js";
import { $, el } from "./format.js";

const VIEWER_KEY = "stewart-console.viewer";   // "on" | "off": the operator's choice, kept
let viewerUrl = null;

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
 * The viser view shown (an iframe) or paused (no iframe: nothing rendered, nothing sent to it).
 * Default: shown, except where the browser renders 3D on the CPU. There a same-site iframe's
 * rendering shares this page's thread and the machine's cores, and was measured to delay the
 * HALT confirmation from ~20 ms to ~250 ms on a 2-core machine: paused until asked for.
 */
function renderViewer() {
  const box = $("viewer-box");
  const toggle = $("viewer-toggle");
  if (!viewerUrl) return;
  let choice = null;
  try { choice = localStorage.getItem(VIEWER_KEY); } catch { /* no storage: defaults */ }
  const software = choice ? null : softwareRenderer();
  const show = choice ? choice === "on" : !software;
  toggle.hidden = false;
  $("viewer-link").hidden = false;
  $("viewer-link").href = viewerUrl;
  if (show) {
    if (!box.querySelector("iframe")) {
      box.replaceChildren(el("iframe", { src: viewerUrl, title: "viser 3D view", "data-testid": "viewer-iframe" }));
    }
    toggle.textContent = "pause";
    toggle.title = "stop rendering the 3D view (frees the CPU on a machine without a GPU)";
  } else {
    const why = software
      ? `Paused: this browser renders 3D on the CPU (${software}), which would slow the whole console.`
      : "Paused.";
    box.replaceChildren(el("div", { class: "hint", id: "viewer-msg", "data-testid": "viewer-msg", text: `${why} Press “show” to display it.` }));
    toggle.textContent = "show";
    toggle.title = "display the 3D view here";
  }
  box.dataset.shown = String(show);
}

export async function loadViewer() {
  $("viewer-toggle").addEventListener("click", () => {
    const shown = $("viewer-box").dataset.shown === "true";
    try { localStorage.setItem(VIEWER_KEY, shown ? "off" : "on"); } catch { /* this page only */ }
    renderViewer();
  });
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
