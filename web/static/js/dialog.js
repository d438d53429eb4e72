// One modal confirmation dialog (<dialog>): Esc or Cancel closes it and answers false.

import { $ } from "./format.js";

let pending = null;

/** Ask; resolves true only when the operator pressed the confirming button. */
export function confirmDialog({ title, body, ok, testid = "confirm-ok" }) {
  const dlg = $("confirm-dialog");
  if (pending) pending(false);
  $("confirm-title").textContent = title;
  const box = $("confirm-body");
  if (typeof body === "string") box.textContent = body;
  else box.replaceChildren(...[].concat(body));
  $("confirm-ok").textContent = ok;
  $("confirm-ok").dataset.testid = testid;
  return new Promise((resolve) => {
    pending = resolve;
    const done = () => {
      dlg.removeEventListener("close", done);
      pending = null;
      resolve(dlg.returnValue === "ok");
    };
    dlg.returnValue = "";
    dlg.addEventListener("close", done);
    dlg.showModal();
    $("confirm-cancel").focus();
  });
}

/** Esc closes any open dialog of the page (the native <dialog> does; this covers the others). */
export function wireEscape(closers) {
  window.addEventListener("keydown", (ev) => {
    if (ev.key !== "Escape") return;
    for (const close of closers) close();
  });
}
