"""Our MinAtar (pgx's port, dcnjax.envs.minatar) against MinAtar's numpy original, game by game.

    python experiments/minatar_fidelity.py --out experiments/results/minatar_fidelity

For each game and policy (random, scripted: dcnjax.studies.minatar_fidelity), ``--episodes``
episodes of each side; their returns and lengths compared by a two-sample KS test, and the
negative controls (MinAtar with sticky actions off, or one rule changed) compared with MinAtar by
the same test. A difference counts as detected at P < ``--alpha``. Writes ``results.json`` (every
comparison) and ``table.md``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import tyro

from dcnjax.envs.minatar import GAMES
from dcnjax.studies import minatar_fidelity as fidelity, provenance


@dataclasses.dataclass(frozen=True)
class Args:
    out: Path = Path("runs/minatar_fidelity")
    """Output folder."""
    episodes: int = 2000
    """Episodes of each side, per game and policy."""
    max_steps: int = 5000
    """Steps after which an episode is cut (on both sides alike)."""
    alpha: float = 0.001
    """A KS test's P below this is a detected difference."""
    games: tuple[str, ...] = GAMES
    """The games."""


def row(kind: str, game: str, policy: str, result: dict, alpha: float) -> dict:
    detected = min(result["return_p"], result["length_p"]) < alpha
    return {"kind": kind, "game": game, "policy": policy, **result, "detected": detected}


def main(args: Args) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    rows, kw = [], dict(max_steps=args.max_steps)
    for game in args.games:
        for policy in fidelity.POLICIES:
            t0 = time.perf_counter()
            theirs = fidelity.play_minatar(game, policy, args.episodes, 1, **kw)
            ours = fidelity.play_ours(game, policy, args.episodes, 0, **kw)
            rows.append(row("ours", game, policy, fidelity.compare(ours, theirs), args.alpha))
            for control in fidelity.CONTROLS:
                changed = fidelity.play_control(control, game, policy, args.episodes, 2, **kw)
                if changed is not None:
                    rows.append(row(control, game, policy, fidelity.compare(changed, theirs), args.alpha))
            print(f"{game} {policy}: {time.perf_counter() - t0:.0f} s; " + "; ".join(
                f"{r['kind']} {'DETECTED' if r['detected'] else 'same'}" for r in rows if r["game"] == game
                and r["policy"] == policy), flush=True)
    info = provenance.environment_info()
    (args.out / "results.json").write_text(json.dumps(
        {"args": {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(args).items()},
         "environment": info, "rows": rows}, indent=1))
    lines = [f"Episodes per side: {args.episodes} (cut at {args.max_steps} steps); detected: KS P < {args.alpha} "
             "on the return or the length.", "",
             "| compared with MinAtar | game | policy | return: ours / MinAtar (KS P) | length: ours / MinAtar (KS P) | detected |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['game']} | {r['policy']} | {r['return_ours']:.2f} / {r['return_theirs']:.2f} "
                     f"({r['return_p']:.3g}) | {r['length_ours']:.1f} / {r['length_theirs']:.1f} ({r['length_p']:.3g}) | "
                     f"{'yes' if r['detected'] else 'no'} |")
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'table.md'}")


if __name__ == "__main__":
    main(tyro.cli(Args))
