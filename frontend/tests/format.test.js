// The dashboard's formatting, checked with node's own test runner
// (`node --test frontend/tests/`, run by `make test`).
import assert from "node:assert/strict";
import { test } from "node:test";

import {
  bounceDepth, clockHandDeg, clockText, confidence, confidenceLine, detailWords, efficiencyPct,
  getUnit, jobStage, level, netClearance, serverEnd, setUnit, signedSpin, spinNumber, spinPerSpeed, spinText,
} from "../src/format.js";

const memory = () => { const m = new Map(); return { getItem: (k) => m.get(k) ?? null, setItem: (k, v) => m.set(k, String(v)) }; };

test("spin in rps to one decimal, in rpm to the nearest 10", () => {
  assert.equal(spinText(83.94, "rps"), "83.9 rps");
  assert.equal(spinText(83.94, "rpm"), "5040 rpm");
  assert.equal(spinNumber(-26.9, "rpm"), "-1610");
  assert.equal(spinText(null, "rps"), "–");
  assert.equal(spinText(Number.NaN, "rpm"), "–");
});

test("the unit is remembered, and only rps or rpm are taken", () => {
  const s = memory();
  assert.equal(getUnit(s), "rps");
  setUnit("rpm", s);
  assert.equal(getUnit(s), "rpm");
  assert.throws(() => setUnit("rad/s", s), /rps or rpm/);
  s.setItem("spinscope.unit", "furlongs");
  assert.equal(getUnit(s), "rps");
  assert.equal(getUnit(undefined), "rps");
});

test("the clock reads to the nearest 15 minutes: 8:59 is 9:00, 12 wraps", () => {
  assert.equal(clockText(269.5), "9:00"); // the pipeline's 8:59 topspin
  assert.equal(clockText(270), "9:00");
  assert.equal(clockText(90.18), "3:00");
  assert.equal(clockText(315.05), "10:30");
  assert.equal(clockText(305.34), "10:15");
  assert.equal(clockText(359), "12:00");
  assert.equal(clockText(-90), "9:00");
  assert.equal(clockText(3.7), "12:00");
  assert.equal(clockText(3.8), "12:15");
  assert.equal(clockText(undefined), "–");
  assert.equal(clockHandDeg(269.5), 270);
});

test("spin efficiency: pure topspin is 100 %, a quarter of gyro lowers it", () => {
  assert.equal(efficiencyPct({ spin_rps: 50, topspin_rps: 50, sidespin_rps: 0 }), 100);
  const g = efficiencyPct({ spin_rps: 50, topspin_rps: 30, sidespin_rps: 40 * 0 + Math.sqrt(50 ** 2 - 30 ** 2 - 20 ** 2) });
  assert.ok(Math.abs(g - 100 * Math.sqrt(50 ** 2 - 20 ** 2) / 50) < 1e-9, String(g));
  assert.equal(efficiencyPct({ spin_rps: 0, topspin_rps: 0, sidespin_rps: 0 }), null);
  assert.equal(efficiencyPct({ spin_rps: 10 }), null);
});

test("spin per speed and signed spin", () => {
  assert.equal(spinPerSpeed({ spin_rps: 88, speed_mps: 8 }, "rps"), "11.0 rps per m/s");
  assert.equal(spinPerSpeed({ spin_rps: 88, speed_mps: 8 }, "rpm"), "660 rpm per m/s");
  assert.equal(spinPerSpeed({ spin_rps: 88, speed_mps: 0 }), "–");
  assert.equal(signedSpin({ spin_rps: 26.9, topspin_rps: -26.8 }), -26.9);
  assert.equal(signedSpin({ spin_rps: 83.9, topspin_rps: 83.9 }), 83.9);
  assert.equal(signedSpin({ spin_rps: null }), null);
});

const TABLE = {
  markers_near_axis: { why: "The markers sit close to the spin axis.", fix: "Re-ink the ball." },
  high_marker_residual: { why: "The markers scatter.", fix: "Check focus." },
};

test("confidence: measured, calculated with its ±, doubtful with why and what to do", () => {
  assert.equal(level({ spin_rps: 80, flags: [], confident: true }), "measured");
  assert.equal(confidence({ spin_rps: 80, flags: [], confident: true, reading: "measured" }, TABLE).label, "measured");
  const calc = confidence({ spin_rps: 60, method: "bounce", flags: ["from_bounce"], uncertainty_rps: 2.14 }, TABLE);
  assert.equal(calc.level, "calculated");
  assert.equal(calc.label, "calculated from the bounce (± 2.1 rps)");
  assert.deepEqual(calc.reasons, []);
  const d = confidence({ spin_rps: 113, flags: ["markers_near_axis", "high_marker_residual"], confident: false }, TABLE, "rpm");
  assert.equal(d.level, "doubtful");
  assert.deepEqual(d.reasons, ["The markers sit close to the spin axis.", "The markers scatter."]);
  assert.equal(d.fix, "Re-ink the ball.");
  assert.equal(confidenceLine({ spin_rps: 113, flags: ["new_flag"] }, TABLE), "doubtful: new flag");
  assert.equal(confidence({ spin_rps: null, flags: ["few_markers"] }, TABLE).label, "not measured");
  assert.equal(confidence({ spin_rps: 0.2, flags: ["no_rotation"] }, TABLE).label, "no rotation");
  // the stored reading wins over what the flags alone would say
  assert.equal(level({ spin_rps: 40, flags: ["bounce_not_found"], reading: "measured" }), "measured");
  assert.equal(confidence({ spin_rps: 2.5, flags: ["rate_uncertain"], uncertainty_rps: 0.31 }, TABLE, "rpm").label, "doubtful (± 20 rpm)");
});

test("net clearance from the trajectory's crossing of the net, bounce depth from the server's end", () => {
  const traj = [{ xyz: [2.8, 0.76, 0.40] }, { xyz: [1.5, 0.76, 0.30] }, { xyz: [1.2, 0.76, 0.25] }, { xyz: [0.7, 0.76, 0.02] }];
  const c = netClearance(traj);
  const zAtNet = 0.30 + ((1.37 - 1.5) / (1.2 - 1.5)) * (0.25 - 0.30);
  assert.ok(Math.abs(c - (zAtNet - 0.02 - 0.1525)) < 1e-9, String(c));
  assert.equal(netClearance([{ xyz: [0.1, 0, 0.2] }, { xyz: [0.5, 0, 0.2] }]), null);
  assert.equal(serverEnd(traj), 2.74);
  const b = bounceDepth({ xyz: [0.7, 0.76, 0.02] }, traj);
  assert.ok(Math.abs(b.depth - 2.04) < 1e-9);
  assert.equal(b.half, "the receiver's half");
  assert.equal(bounceDepth({ xyz: [0.7, 0.76, 0.02] }, []).depth, null);
  assert.equal(bounceDepth(null, traj), null);
});

test("API errors in words, not pydantic's", () => {
  assert.equal(detailWords([{ loc: ["path", "serve_id"], msg: "Input should be a valid integer, unable to parse string as an integer" }]), "serve id must be a whole number");
  assert.equal(detailWords([{ loc: ["body", "top"], msg: "Input should be less than or equal to 9.9" }]), "top must be at most 9.9");
  assert.equal(detailWords([{ loc: ["body", "name"], msg: "Value error, must not be blank" }]), "name must not be blank");
  assert.equal(detailWords("plain text"), "plain text");
});

test("progress: the recording moves the bar, the stages only forward", () => {
  const rec = jobStage({ status: "running", stage: "capture", done: 150, total: 300, attempts: 1 });
  assert.equal(rec.text, "Recording — 150 / 300 frames");
  assert.ok(rec.frac > 0.3 && rec.frac < 0.4, String(rec.frac));
  const order = ["starting", "capture", "detect", "reconstruct", "spin"];
  const fracs = order.flatMap((st) => [0, 1].map((d) => jobStage({ status: "running", stage: st, done: d, total: 1, attempts: 1 }).frac));
  assert.deepEqual(fracs, [...fracs].sort((a, b) => a - b));
  assert.equal(jobStage({ status: "done", stage: "spin", done: 2, total: 2, attempts: 1 }).frac, 1);
  assert.equal(jobStage({ status: "queued", attempts: 0 }).text, "Waiting for a worker…");
  assert.equal(jobStage({ status: "running", stage: "detect", done: 1, total: 2, attempts: 2 }).text, "Finding the ball and markers — 1 / 2 frames (attempt 2)");
});
