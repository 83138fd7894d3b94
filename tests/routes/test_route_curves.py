"""The curves router: the reference curve, the planner, too few serves."""

from __future__ import annotations

from spinscope.curve import curve_report, reference_samples
from spinscope.machine import allowed


def test_reference_curve_and_planner(client, coach) -> None:
    r = client.get("/api/curves?machine_id=1&phase=pre", headers=coach).json()
    cli = curve_report(reference_samples(), "pre")
    assert r["quadratic"]["coefficients"] == cli["coefficients"] and r["n"] == 30
    p = client.post("/api/curves/plan", json={"machine_id": 1, "spin_type": "backspin",
                                             "rps": 40}, headers=coach).json()
    assert len(p["plans"]) == 5
    for plan in p["plans"]:
        assert plan["bottom"] > plan["top"] and allowed(plan["top"], plan["bottom"])
        assert abs(plan["rps"] - 40) < 2 * plan["rps_std"]
    r = client.post("/api/curves/plan", json={"machine_id": 1, "spin_type": "curl",
                                             "rps": 40}, headers=coach)
    assert r.status_code == 422


def test_curve_needs_enough_serves(client, coach) -> None:
    m = client.post("/api/machines", json={"name": "hall machine"}, headers=coach).json()
    r = client.get(f"/api/curves?machine_id={m['id']}", headers=coach).json()
    assert "at least 3" in r["quadratic"]["error"] and r["n"] == 0
    r = client.post("/api/curves/plan", json={"machine_id": m["id"], "spin_type": "topspin",
                                             "rps": 50}, headers=coach)
    assert r.status_code == 409
