import { esc } from "../format.js";
import { main } from "../page.js";

const WHAT = { serve: "serve", summary: "session" };

// A page or record that does not exist, said in words, with the way back.
export function pageNotFound(page, arg, message) {
  const what = WHAT[page];
  const text = what && arg !== undefined
    ? (/^\d+$/.test(arg) ? `There is no ${what} #${esc(arg)}${message ? ` (${esc(message)})` : ""}.` : `“${esc(arg)}” is not a ${what} number: ${what}s are numbered 1, 2, 3…`)
    : `There is no page “${esc(page)}”.`;
  main.innerHTML = `<div class="panel" data-testid="not-found"><h1>Not found</h1><p>${text}</p>
    <p><a href="#/history">Serve history</a> · <a href="#/capture">Capture a serve</a></p></div>`;
}
