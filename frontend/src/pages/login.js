import { api, state } from "../api.js";
import { esc } from "../format.js";
import { main } from "../page.js";

export function renderLogin(message, after) {
  document.getElementById("nav").hidden = true;
  document.getElementById("who").innerHTML = "";
  main.innerHTML = `<div class="panel login">
    <h1>Log in</h1>
    <form id="login" class="stack">
      <label>User name <input name="username" autocomplete="username" required></label>
      <label>Password <input name="password" type="password" autocomplete="current-password" required></label>
      <button type="submit">Log in</button><div class="err" id="login-err" role="alert">${esc(message ?? "")}</div>
    </form></div>`;
  document.getElementById("login").addEventListener("submit", async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const r = await api("/api/auth/login", { method: "POST", body: { username: f.get("username"), password: f.get("password") } });
      state.token = r.token;
      sessionStorage.setItem("token", r.token);
      after();
    } catch (err) { document.getElementById("login-err").textContent = err.message; }
  });
}
