"""The render-peer benchmark's table and the targets' verdicts, from measured results
(benchmarks/peers_render.py's per-scene dicts)."""

from __future__ import annotations

TARGET = 0.01


LABELS = {"ours-tree": "manylights `tree`", "ours-ris": "manylights `ris` (8 by power)",
          "ours-learned": "manylights `learned`", "ours-power": "manylights `power`",
          "mitsuba-power": "Mitsuba 3, emitters by power", "cycles-tree": "Cycles, light tree",
          "luxcore-dlscache": "LuxCore, DLS cache"}


def rows_for(scene: dict) -> list[dict]:
    rows = []
    for label, e in scene.get("entrants", {}).items():
        tr, tw = e["ttt_render"], e["ttt_wall"]
        rows.append({
            "scene": f"{scene['scene']} ({scene['width']}x{scene['height']}, {scene['lights']} lights)",
            "renderer": LABELS[label],
            f"s to {TARGET} (render)": ttt_cell(tr),
            f"s to {TARGET} (wall)": ttt_cell(tw),
            "relMSE at 1 spp": e["relmse_1spp"],
            "M samples/s (render)": e["msamples_per_s_render"],
            "fixed s per call": e["fixed_s"],
            "1-spp call s": e["call_1spp_s"],
            "largest spp": e["largest_spp"],
            "bias floor": e["agreement"]["bias_floor"] if e["agreement"] else None,
        })
    return rows


def ttt_cell(t: dict):
    if t["seconds"] is None:
        return "not reached"
    return f"{t['seconds']:.3g}" if t["how"] == "interpolated" else f"<= {t['seconds']:.3g}"


def _reached(scene: dict, label: str, kind: str) -> float | None:
    e = scene.get("entrants", {}).get(label)
    if not e or kind not in e or e[kind]["how"] != "interpolated":
        return None
    return e[kind]["seconds"]


def target_notes(scenes: dict) -> list[str]:
    notes = []
    for name in ("many-1000", "many-1000-open"):
        m = scenes.get(name)
        if not m or "entrants" not in m:
            continue
        for kind, what in (("ttt_render", "render phase"), ("ttt_wall", "wall"),
                           ("ttt_own_timer", "Mitsuba by Dr.Jit's kernel time")):
            ours = _reached(m, "ours-tree", "ttt_render" if kind == "ttt_own_timer" else kind)
            theirs = _reached(m, "mitsuba-power", kind)
            if ours and theirs:
                r = ours / theirs
                notes.append(f"target: {name}, `tree` time to {TARGET} <= 0.5x Mitsuba's "
                             f"(power), {what}: {ours:.3g} s / {theirs:.3g} s = {r:.2f}x: "
                             + ("met" if r <= 0.5 else "NOT met"))
            else:
                notes.append(f"target: {name}, `tree` against Mitsuba, {what}: not "
                             "measurable (a curve did not reach the target, or Mitsuba did not run)")
    for name in ("rooms-1k", "rooms-10k"):
        s = scenes.get(name)
        if not s or "entrants" not in s:
            continue
        for kind, what in (("ttt_render", "render phase"), ("ttt_wall", "wall"),
                           ("ttt_own_timer", "peers by their own timers where they have one")):
            ours = _reached(s, "ours-learned", "ttt_render" if kind == "ttt_own_timer" else kind)
            peers = {k: _reached(s, k, kind) or (_reached(s, k, "ttt_render")
                                                 if kind == "ttt_own_timer" else None)
                     for k in s["entrants"] if not k.startswith("ours-")}
            peers = {k: v for k, v in peers.items() if v}
            if ours and peers:
                best = min(peers, key=peers.get)
                r = ours / peers[best]
                notes.append(f"target: {name}, `learned` time to {TARGET} <= 0.25x the best "
                             f"peer's ({best}), {what}: {ours:.3g} s / {peers[best]:.3g} s = "
                             f"{r:.2f}x: " + ("met" if r <= 0.25 else "NOT met"))
            else:
                notes.append(f"target: {name}, `learned` against the best peer, {what}: not "
                             "measurable (a curve did not reach the target, or no peer ran)")
    return notes
