// Jobs the coach cannot lose: follow a job's events, find the running ones
// again after a reload or a page change.

import { api, state } from "./api.js";
import { jobStage } from "./format.js";
import { onLeave } from "./page.js";

// Follow a job's server-sent events; ``show(job)`` on each change. Resolves
// with the job when it ends; the stream closes when the page is left.
export function followJob(jobId, show = () => {}) {
  return new Promise((resolve) => {
    const es = new EventSource(`/api/jobs/${jobId}/events?token=${encodeURIComponent(state.token)}`);
    onLeave(() => es.close());
    es.addEventListener("progress", (e) => show(JSON.parse(e.data)));
    es.addEventListener("end", (e) => { const j = JSON.parse(e.data); show(j); es.close(); resolve(j); });
    es.onerror = () => { /* the browser reconnects by itself */ };
  });
}

export function progressShower(stageEl, barEl) {
  return (j) => {
    const { text, frac } = jobStage(j);
    stageEl.textContent = text;
    // the bar never moves back (a retry restarts the stages, not the coach's wait)
    const w = Math.max(Math.round(100 * frac), j.status === "failed" ? 0 : parseFloat(barEl.style.width) || 0);
    barEl.style.width = `${w}%`;
  };
}

// The newest capture still queued or running (a coach's), or null.
export async function unfinishedCapture() {
  if (state.me?.role !== "coach") return null;
  const [running, queued] = await Promise.all([api("/api/jobs?status=running&limit=20"), api("/api/jobs?status=queued&limit=20")]);
  const jobs = [...running, ...queued].filter((j) => j.kind === "capture").sort((a, b) => b.id - a.id);
  return jobs[0] ?? null;
}

// Call ``reload`` when any of these serves' jobs ends (pages showing a serve
// still being measured update by themselves); returns the job ids followed.
export function reloadWhenDone(serves, reload) {
  const pending = serves.filter((s) => s.job && ["queued", "running"].includes(s.job.status));
  let fired = false;
  // Two streams at most: a browser holds six connections per server, and
  // the others are followed after the reload these trigger.
  const follow = pending.slice(0, 2);
  for (const s of follow) {
    followJob(s.job.id).then(() => { if (!fired) { fired = true; reload(); } });
  }
  return follow.map((s) => s.job.id);
}
