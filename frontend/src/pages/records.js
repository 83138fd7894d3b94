// Players, logins and machines: the records a club keeps.

import { api } from "../api.js";
import { esc, when } from "../format.js";
import { $, main, messages, refresh } from "../page.js";

export async function pagePlayers() {
  const [players, machines, tokens] = await Promise.all([api("/api/players"), api("/api/machines"), api("/api/tokens")]);
  main.innerHTML = `<h1>Players, logins and machines</h1>
  <div class="grid">
  <div class="panel"><h2>Players</h2>
    <div class="table-wrap"><table><thead><tr><th>Name</th><th>Hand</th><th>Added</th></tr></thead><tbody>${players.map((p) => `<tr><td><a href="#/history">${esc(p.name)}</a></td><td>${esc(p.handedness ?? "–")}</td><td>${esc(when(p.created_at))}</td></tr>`).join("") || '<tr><td colspan="3" class="muted">none yet</td></tr>'}</tbody></table></div>
    <form id="player-form" class="row"><label>Name <input name="name" required maxlength="100"></label>
      <label>Hand <select name="handedness"><option value="">–</option><option value="right">right</option><option value="left">left</option></select></label>
      <button type="submit">Add player</button></form><div class="msg" id="player-msg" role="status"></div></div>
  <div class="panel"><h2>Logins</h2>
    <p class="muted">A player's login sees that player's serves only; a coach's sees and runs everything.</p>
    <form id="user-form" class="row"><label>User name <input name="username" required maxlength="64" autocomplete="off"></label>
      <label>Password <input name="password" type="password" required minlength="10" autocomplete="new-password"></label>
      <label>Role <select name="role"><option value="player">player</option><option value="coach">coach</option></select></label>
      <label>Player <select name="player_id"><option value="">—</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
      <button type="submit">Create login</button></form><div class="msg" id="user-msg" role="status"></div>
    <h3>Logged in now</h3><div class="table-wrap"><table><thead><tr><th>User</th><th>Role</th><th>Expires</th><th><span class="sr-only">action</span></th></tr></thead><tbody>${tokens.map((t) => `<tr><td>${esc(t.username)}</td><td>${esc(t.role)}</td><td>${esc(when(t.expires_at))}</td><td><button class="secondary" data-revoke="${esc(t.id)}">Log out</button></td></tr>`).join("")}</tbody></table></div></div>
  <div class="panel"><h2>Machines</h2>
    <div class="table-wrap"><table><thead><tr><th>Name</th><th>Notes</th></tr></thead><tbody>${machines.map((m) => `<tr><td>${esc(m.name)}${m.reference ? ' <span class="muted">(reference curves)</span>' : ""}</td><td>${esc(m.notes)}</td></tr>`).join("")}</tbody></table></div>
    <form id="machine-form" class="row"><label>Name <input name="name" required maxlength="100"></label><label>Notes <input name="notes" maxlength="2000"></label>
      <button type="submit">Add machine</button></form><div class="msg" id="machine-msg" role="status"></div></div></div>`;
  const pm = messages($("player-msg")), um = messages($("user-msg")), mm = messages($("machine-msg"));
  const addPlayer = async (allowDuplicate) => {
    const f = new FormData($("player-form"));
    try {
      const p = await api("/api/players", { method: "POST", body: { name: f.get("name"), handedness: f.get("handedness") || null, allow_duplicate: allowDuplicate } });
      await refresh();
      messages($("player-msg")).ok(`${p.name} added.`);
    } catch (err) {
      pm.fail(err);
      if (err.status === 409) {
        $("player-msg").insertAdjacentHTML("beforeend", ' <button class="secondary" id="add-anyway">Add a second player of this name</button>');
        $("add-anyway").onclick = () => addPlayer(true);
      }
    }
  };
  $("player-form").onsubmit = (e) => { e.preventDefault(); addPlayer(false); };
  $("user-form").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const u = await api("/api/users", { method: "POST", body: { username: f.get("username"), password: f.get("password"), role: f.get("role"), player_id: f.get("player_id") ? Number(f.get("player_id")) : null } });
      e.target.reset();
      um.ok(`Login “${u.username}” created (${u.role}).`);
    } catch (err) { um.fail(err); }
  };
  $("machine-form").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const m = await api("/api/machines", { method: "POST", body: { name: f.get("name"), notes: f.get("notes") } });
      await refresh();
      messages($("machine-msg")).ok(`Machine “${m.name}” added.`);
    } catch (err) { mm.fail(err); }
  };
  for (const b of document.querySelectorAll("[data-revoke]")) {
    b.onclick = async () => {
      try { await api(`/api/tokens/${b.dataset.revoke}`, { method: "DELETE" }); await refresh(); } catch (err) { um.fail(err); }
    };
  }
}
