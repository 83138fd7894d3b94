// What every page shares: the main element, and what to undo when the coach
// leaves a page (event streams, timers, charts).

export const main = document.getElementById("main");
export const $ = (id) => document.getElementById(id);

let undo = [];
export const onLeave = (fn) => { undo.push(fn); };
export function leavePage() {
  for (const fn of undo) { try { fn(); } catch { /* already gone */ } }
  undo = [];
}

// A message area that clears when the next action succeeds: ``ok(text)``
// shows a confirmation, ``fail(err)`` the error, ``clear()`` empties it.
export function messages(el) {
  return {
    clear() { el.textContent = ""; el.className = "msg"; },
    ok(text) { el.textContent = text; el.className = "msg ok"; },
    fail(err) { el.textContent = err?.message ?? String(err); el.className = "msg err"; },
  };
}

// Draw the current page again (a result landed, the unit changed).
let redraw = () => {};
export const setRedraw = (fn) => { redraw = fn; };
export const refresh = () => redraw();
