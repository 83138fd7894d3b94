// Formatting a coach reads: numbers, units, the clock face, confidence in words.
// Pure functions (no DOM): node's test runner checks them (frontend/tests/).

export const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
export const isNum = (v) => typeof v === "number" && Number.isFinite(v);
export const fmt = (v, d = 1) => (isNum(v) ? Number(v).toFixed(d) : "–");
export const when = (t) => new Date(t * 1000).toLocaleString();

// ---------------------------------------------------------------------------
// Spin units: rps or rpm, the coach's choice, remembered in the browser.

export const UNITS = ["rps", "rpm"];
const UNIT_KEY = "spinscope.unit";

export function getUnit(storage = globalThis.localStorage) {
  try { const u = storage?.getItem(UNIT_KEY); return UNITS.includes(u) ? u : "rps"; } catch { return "rps"; }
}

export function setUnit(unit, storage = globalThis.localStorage) {
  if (!UNITS.includes(unit)) throw new Error(`unit must be rps or rpm, not ${unit}`);
  try { storage?.setItem(UNIT_KEY, unit); } catch { /* private mode: not remembered */ }
  return unit;
}

// A spin rate (given in rps) in the unit: the number alone, rps to 1 decimal,
// rpm to the nearest 10 (a coach's rpm is never read closer than that).
export function spinNumber(rps, unit = "rps") {
  if (!isNum(rps)) return "–";
  if (unit === "rpm") return String(Math.round((rps * 60) / 10) * 10);
  return rps.toFixed(1);
}

export const spinText = (rps, unit = "rps") => (isNum(rps) ? `${spinNumber(rps, unit)} ${unit}` : "–");

// ± of a rate in the unit ("± 2.1 rps", "± 130 rpm").
export function plusMinus(rps, unit = "rps") {
  if (!isNum(rps)) return "";
  return unit === "rpm" ? `± ${Math.max(10, Math.round((rps * 60) / 10) * 10)} rpm` : `± ${Math.max(rps, 0.1).toFixed(1)} rps`;
}

// ---------------------------------------------------------------------------
// The clock face: the spin axis's tilt seen from behind the server, rounded to
// 15 minutes as TrackMan shows it (9:00 is pure topspin, 3:00 pure backspin).

export function clockText(deg) {
  if (!isNum(deg)) return "–";
  const minutes = ((Math.round((((deg % 360) + 360) % 360) / 360 * 720 / 15) * 15) % 720 + 720) % 720;
  const h = Math.floor(minutes / 60), m = minutes % 60;
  return `${h || 12}:${String(m).padStart(2, "0")}`;
}

// The dial hand's angle (degrees clockwise from 12) for the rounded reading.
export const clockHandDeg = (deg) => (isNum(deg) ? (Math.round((((deg % 360) + 360) % 360) / 7.5) * 7.5) % 360 : null);

// ---------------------------------------------------------------------------
// Derived values

// Share of the spin that turns the flight (top + side) rather than drilling
// along it (gyro): 100 % for pure topspin, backspin or sidespin.
export function efficiencyPct(seg) {
  if (!seg || !isNum(seg.spin_rps) || seg.spin_rps <= 0 || !isNum(seg.topspin_rps) || !isNum(seg.sidespin_rps)) return null;
  return Math.min(100, (100 * Math.hypot(seg.topspin_rps, seg.sidespin_rps)) / seg.spin_rps);
}

// Spin per unit of ball speed: "9.6 rps per m/s" (or rpm per m/s).
export function spinPerSpeed(seg, unit = "rps") {
  if (!seg || !isNum(seg.spin_rps) || !isNum(seg.speed_mps) || seg.speed_mps <= 0) return "–";
  const v = seg.spin_rps / seg.speed_mps;
  return unit === "rpm" ? `${Math.round(v * 60)} rpm per m/s` : `${v.toFixed(1)} rps per m/s`;
}

// Signed spin (topspin +, backspin −) for the calibration curves: the rate
// with the sign of its topspin component.
export function signedSpin(seg) {
  if (!seg || !isNum(seg.spin_rps)) return null;
  return isNum(seg.topspin_rps) && seg.topspin_rps < 0 ? -seg.spin_rps : seg.spin_rps;
}

// ---------------------------------------------------------------------------
// Confidence in words: what the number is, why it is in doubt, what to do.

export const LEVELS = {
  measured: { label: "measured", cls: "ok" },
  calculated: { label: "calculated", cls: "calc" },
  doubtful: { label: "doubtful", cls: "warn" },
  no_rotation: { label: "no rotation", cls: "calc" },
  none: { label: "not measured", cls: "warn" },
};

// The level of a segment as the API gives it (``reading``), else from its
// method, flags and number (results stored before readings were kept).
export function level(seg) {
  if (!seg) return "none";
  if (seg.reading && LEVELS[seg.reading]) return seg.reading;
  if (!isNum(seg.spin_rps)) return "none";
  if (seg.method === "bounce" || seg.method === "flight") return "calculated";
  const flags = seg.flags ?? [];
  if (flags.length === 1 && flags[0] === "no_rotation") return "no_rotation";
  return flags.length || seg.confident === false ? "doubtful" : "measured";
}

// { level, label, cls, reasons: [why…], fix } for a segment; ``table`` is
// GET /api/flags's "flags" (why and fix per flag); an unknown flag reads as words.
export function confidence(seg, table = {}, unit = "rps") {
  const lv = level(seg);
  const base = LEVELS[lv];
  const flags = (seg?.flags ?? []).filter((f) => !(lv === "calculated" && f === "from_bounce"));
  const reasons = lv === "measured" ? [] : flags.map((f) => table[f]?.why ?? f.replaceAll("_", " "));
  const fix = lv === "measured" ? "" : (flags.map((f) => table[f]?.fix).find((x) => x) ?? "");
  let label = base.label;
  if (lv === "calculated") label = `calculated ${seg.method === "bounce" ? "from the bounce" : "from the flight"}`;
  const pm = plusMinus(seg?.uncertainty_rps, unit);
  if (pm && (lv === "calculated" || lv === "doubtful" || flags.includes("rate_uncertain"))) label += ` (${pm})`;
  return { level: lv, label, cls: base.cls, reasons, fix };
}

// One line for tables and tooltips: "doubtful (± 2.1 rps): why; why — fix".
export function confidenceLine(seg, table = {}, unit = "rps") {
  const c = confidence(seg, table, unit);
  return c.reasons.length ? `${c.label}: ${c.reasons.join("; ")}${c.fix ? ` — ${c.fix}` : ""}` : c.label;
}

// ---------------------------------------------------------------------------
// The flight: net clearance and bounce depth from result.json's trajectory.

export const TABLE = { L: 2.74, W: 1.525, net: 0.1525, ball_r: 0.02 };

// Height of the ball's bottom above the net where the flight crosses it
// (metres), or null where the trajectory does not cross the net's plane.
export function netClearance(traj) {
  const xm = TABLE.L / 2;
  for (let k = 1; k < (traj?.length ?? 0); k++) {
    const [x0, , z0] = traj[k - 1].xyz, [x1, , z1] = traj[k].xyz;
    if ((x0 - xm) * (x1 - xm) <= 0 && x0 !== x1) {
      const z = z0 + ((xm - x0) / (x1 - x0)) * (z1 - z0);
      return z - TABLE.ball_r - TABLE.net;
    }
  }
  return null;
}

// Which end the serve came from: the end line the flight leaves (x = 0 or
// x = L), from the trajectory's direction along the table; null if unknown.
export function serverEnd(traj) {
  if (!traj || traj.length < 2) return null;
  const dx = traj.at(-1).xyz[0] - traj[0].xyz[0];
  return Math.abs(dx) < 0.05 ? null : dx > 0 ? 0 : TABLE.L;
}

// Where the bounce landed: metres from the server's end line (when the
// flight tells which end that is) and from the centre line, and on whose half.
export function bounceDepth(bounce, traj) {
  if (!bounce?.xyz) return null;
  const [x, y] = bounce.xyz;
  const end = serverEnd(traj);
  const depth = end === null ? null : Math.abs(x - end);
  return { x, depth, across: y - TABLE.W / 2, half: depth === null ? null : depth < TABLE.L / 2 ? "the server's half" : "the receiver's half" };
}

// ---------------------------------------------------------------------------
// Errors in words: the API's messages, phrased for a person.

const PYDANTIC = [
  [/^Input should be a valid integer.*$/, "must be a whole number"],
  [/^Input should be a valid number.*$/, "must be a number"],
  [/^Input should be greater than or equal to (.*)$/, "must be at least $1"],
  [/^Input should be less than or equal to (.*)$/, "must be at most $1"],
  [/^Field required$/, "is required"],
  [/^String should have at least 1 character$/, "is required"],
  [/^Value error, (.*)$/, "$1"],
];

export function fieldWords(msg) {
  for (const [re, out] of PYDANTIC) if (re.test(msg)) return msg.replace(re, out);
  return msg;
}

// The API's 422 detail list as one sentence: "top must be at most 9.9".
export function detailWords(detail) {
  if (!Array.isArray(detail)) return String(detail ?? "");
  return detail.map((d) => {
    const field = (d.loc ?? []).filter((x) => x !== "body" && x !== "query" && x !== "path").join(".");
    return `${field.replaceAll("_", " ")} ${fieldWords(d.msg ?? "")}`.trim();
  }).join("; ");
}

// A job's stage as the coach reads it, what it counts, and its share of the
// bar. The shares follow where a simulated serve's time goes on 2 cores
// (recording 56 of 81 s, finding the ball most of the rest, the 3D flight
// and the spin 2–3 s); an import starts at "detect".
export const STAGES = {
  starting: { words: "Starting", bar: [0, 0.02] },
  capture: { words: "Recording", unit: "frames", bar: [0.02, 0.65] },
  detect: { words: "Finding the ball and markers", unit: "frames", bar: [0.65, 0.93] },
  reconstruct: { words: "Rebuilding the 3D flight", bar: [0.93, 0.95] },
  spin: { words: "Measuring the spin", unit: "segments", bar: [0.95, 1] },
  done: { words: "Done", bar: [1, 1] },
};

export function jobStage(j) {
  const st = STAGES[j.stage] ?? { words: j.stage ? j.stage.replaceAll("_", " ") : "Queued", bar: [0, 0] };
  const running = j.status === "running";
  const part = st.unit && j.total && running ? ` — ${j.done} / ${j.total} ${st.unit}` : "";
  const text = { queued: "Waiting for a worker…", done: "Done", failed: "Failed" }[j.status] ?? `${st.words}${part}`;
  const [lo, hi] = st.bar;
  const frac = j.status === "done" ? 1 : lo + (hi - lo) * (j.total ? Math.min(j.done / j.total, 1) : 0);
  return { text: `${text}${j.attempts > 1 ? ` (attempt ${j.attempts})` : ""}`, frac };
}
