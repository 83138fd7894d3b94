// Players, logins, machines and capture stations: the records a club keeps.

import { api } from "../api.js";
import { esc, when } from "../format.js";
import { $, main, messages, refresh } from "../page.js";

export async function pagePlayers() {
  const [players, machines, tokens, stations, rigs] = await Promise.all([api("/api/players"), api("/api/machines"), api("/api/tokens"), api("/api/stations"), api("/api/rigs")]);
  const rigName = Object.fromEntries(rigs.map((r) => [r.id, `${r.name} v${r.version}`]));
  main.innerHTML = `<h1>Players, logins, machines and stations</h1>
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
      <button type="submit">Add machine</button></form><div class="msg" id="machine-msg" role="status"></div></div>
  <div class="panel span-all"><h2>Capture stations</h2>
    <p class="muted">The computer beside a table's cameras: it records each ball and uploads it here (<code>spinscope station --server … --key …</code>). Its key is shown once, when it is made.</p>
    <div class="table-wrap" tabindex="0" role="region" aria-label="capture stations"><table id="stations"><thead><tr><th>Table</th><th>Rig</th><th>Last seen</th><th class="num">Serves</th><th class="num">Arriving</th><th>Key</th><th><span class="sr-only">actions</span></th></tr></thead><tbody>${stations.map((st) => `<tr><td>${esc(st.name)}</td><td>${esc(rigName[st.rig_id] ?? "–")}</td><td>${esc(st.last_seen_at ? when(st.last_seen_at) : "never")}</td><td class="num">${esc(st.serves)}</td><td class="num">${esc(st.uploads_open)}</td><td>${st.revoked_at ? '<span class="err">revoked</span>' : `<code>${esc(st.key_hint)}…</code>`}</td><td><button class="secondary" data-newkey="${esc(st.id)}">New key</button>${st.revoked_at ? "" : ` <button class="secondary" data-revoke-station="${esc(st.id)}">Revoke</button>`}</td></tr>`).join("") || '<tr><td colspan="7" class="muted">none yet</td></tr>'}</tbody></table></div>
    <form id="station-form" class="row"><label>Table <input name="name" required maxlength="100" placeholder="table 3"></label>
      <label>Rig <select name="rig_id"><option value="">—</option>${rigs.map((r) => `<option value="${r.id}">${esc(`${r.name} v${r.version}`)}</option>`).join("")}</select></label>
      <button type="submit">Add station</button></form><div class="msg" id="station-msg" role="status"></div></div></div>`;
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
  const sm = messages($("station-msg"));
  const showKey = async (answer, what) => {
    await refresh();
    $("station-msg").innerHTML = `${esc(what)} Give this key to the station — it is shown only now: <code id="station-key">${esc(answer.key)}</code>`;
  };
  $("station-form").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const a = await api("/api/stations", { method: "POST", body: { name: f.get("name"), rig_id: f.get("rig_id") ? Number(f.get("rig_id")) : null } });
      await showKey(a, `Station “${a.station.name}” added.`);
    } catch (err) { sm.fail(err); }
  };
  for (const b of document.querySelectorAll("[data-newkey]")) {
    b.onclick = async () => {
      try { await showKey(await api(`/api/stations/${b.dataset.newkey}/key`, { method: "POST" }), "New key made; the old one no longer works."); } catch (err) { sm.fail(err); }
    };
  }
  for (const b of document.querySelectorAll("[data-revoke-station]")) {
    b.onclick = async () => {
      try { await api(`/api/stations/${b.dataset.revokeStation}/revoke`, { method: "POST" }); await refresh(); messages($("station-msg")).ok("Key revoked: the station is refused until it gets a new one."); } catch (err) { sm.fail(err); }
    };
  }
  for (const b of document.querySelectorAll("[data-revoke]")) {
    b.onclick = async () => {
      try { await api(`/api/tokens/${b.dataset.revoke}`, { method: "DELETE" }); await refresh(); } catch (err) { um.fail(err); }
    };
  }
}
