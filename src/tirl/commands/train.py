"""`tirl train`: SAC with an input-transformation defense (paper Algorithm 1)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

from tirl.errors import UsageError
from tirl.presets import PRESETS
from tirl.transforms import DEFENSES
from tirl.transforms.bdr import BDR_MODES
from tirl.transforms.vq import VQ_MODES

if TYPE_CHECKING:  # the CLI imports torch-free; the run module loads when the command runs
    from tirl.run import TrainConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a SAC agent with an input-transformation defense")
    p.add_argument("--env", default="InvertedPendulum-v5", help=f"one of {', '.join(PRESETS)}")
    p.add_argument("--defense", default="none", help=f"one of {', '.join(DEFENSES)}")
    p.add_argument("--bin-width", type=float, help="BDR bin width bW (default: paper preset)")
    p.add_argument("--bdr-mode", default="round", choices=BDR_MODES)
    p.add_argument("--codebook-size", type=int, help="VQ codebook size K (default: paper preset)")
    p.add_argument("--vq-mode", default="kmeans", choices=VQ_MODES)
    p.add_argument("--steps", type=int, help="environment steps (default: paper preset)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", help="several seeds (1-5 or 1,3,7) trained in one process as a batched ensemble; "
                                   "one run directory each (under --out if given)")
    p.add_argument("--warmup", type=int, help="uniform-random steps before updates (default: preset)")
    p.add_argument("--norm-freeze", default="warmup",
                   help="when normalizer statistics stop updating: 'warmup' (end of warm-up), a step, or 'never'")
    p.add_argument("--sa-reg", type=float, default=0.0, metavar="KAPPA",
                   help="SA regularizer weight kappa (SAC-SA; with --defense bdr/vq: TIRL + SA); 0 is off")
    p.add_argument("--sa-eps", type=float, help="SA regularizer eps-ball radius (default: the preset attack eps)")
    p.add_argument("--sa-steps", type=int, default=5, help="PGD steps per update for the SA regularizer")
    p.add_argument("--sa-ramp", type=int, help="steps to ramp the SA radius from 0 after warm-up "
                                                "(default: a quarter of the post-warm-up steps)")
    p.add_argument("--pa-atla", action="store_true",
                   help="PA-ATLA: train against a PA-AD adversary retrained during training (costly; see --atla-steps)")
    p.add_argument("--atla-steps", type=int, default=20_000,
                   help="PPO steps per adversary training with --pa-atla (about 550 steps/s on 2 cores)")
    p.add_argument("--atla-eps", type=float, help="PA-ATLA adversary radius (default: the preset attack eps)")
    p.add_argument("--atla-every", type=int, help="steps between adversary trainings "
                                                  "(default: a quarter of the post-warm-up steps)")
    p.add_argument("--atla-ramp", type=int, help="steps to ramp the PA-ATLA radius from 0 after warm-up, each adversary "
                                                 "training continuing the last one's PPO (default: a quarter of the "
                                                 "post-warm-up steps; 0: the full radius at once)")
    p.add_argument("--precision", default="auto",
                   help="auto (bf16 where the hardware has native bf16: AMX or AVX512-BF16 CPUs, CUDA; else fp32), "
                        "fp32, or bf16: the SAC update's matmuls under bf16 autocast")
    p.add_argument("--action-range", default="env",
                   help="env: the policy's [-1, 1] rescaled to the environment's bounds; unit: sent unscaled, as the "
                        "official code did (its InvertedPendulum used a third of the [-3, 3] force range)")
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--checkpoint-every", type=int, default=10_000)
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--device", default="auto",
                   help="auto (a CUDA device where torch sees one, else the CPU), cpu or cuda: where the networks "
                        "and updates run; not part of the run (it resumes and evaluates on any device)")
    p.add_argument("--out", type=Path, help="run directory (default: runs/<env>-<defense>-s<seed>)")
    p.add_argument("--resume", type=Path, nargs="+", metavar="DIR",
                   help="continue the run in DIR from its last checkpoint (several: as one ensemble)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from tirl import train as training
    from tirl.device import resolve_device
    from tirl.precision import resolve_precision
    from tirl.presets import preset
    from tirl.run import TrainConfig
    from tirl.seeds import parse_seeds, resume_seeds, start_seeds

    torch.set_num_threads(args.threads)
    device, progress = resolve_device(args.device), not args.no_progress
    if args.resume is not None and len(args.resume) > 1:
        return report(resume_seeds(args.resume, steps=args.steps, progress=progress, device=device).train())
    if args.resume is not None:
        trainer = training.resume(args.resume[0], steps=args.steps, progress=progress, device=device)
    else:
        preset(args.env)
        if args.pa_atla and args.atla_steps < 1:
            raise UsageError(f"--atla-steps must be >= 1 with --pa-atla, got {args.atla_steps}")
        if not args.pa_atla and (args.atla_eps, args.atla_every, args.atla_ramp) != (None, None, None):
            raise UsageError("--atla-eps, --atla-every and --atla-ramp need --pa-atla")
        if args.defense not in DEFENSES:
            raise UsageError(f"unknown defense {args.defense!r}; valid: {', '.join(DEFENSES)}")
        config = TrainConfig(env_id=args.env, defense=args.defense, bin_width=args.bin_width,
                             codebook_size=args.codebook_size, bdr_mode=args.bdr_mode, vq_mode=args.vq_mode,
                             steps=args.steps, seed=args.seed, warmup_steps=args.warmup,
                             norm_freeze=str(args.norm_freeze), eval_every=args.eval_every,
                             checkpoint_every=args.checkpoint_every, sa_reg=args.sa_reg, sa_eps=args.sa_eps,
                             sa_steps=args.sa_steps, sa_ramp=args.sa_ramp,
                             atla_steps=args.atla_steps if args.pa_atla else 0, atla_eps=args.atla_eps,
                             atla_every=args.atla_every, precision=resolve_precision(args.precision, device.type),
                             action_range=args.action_range)
        if args.pa_atla:
            config = dataclasses.replace(config, atla_ramp=atla_ramp(config, args.atla_ramp))
        sa = ("-sa" if args.sa_reg else "") + ("-pa-atla" if args.pa_atla else "")
        if args.seeds is not None:
            seeds = parse_seeds(args.seeds)
            outs = [(args.out or Path("runs")) / f"{args.env}-{args.defense}{sa}-s{seed}" for seed in seeds]
            return report(start_seeds(config, seeds, outs, progress=progress, device=device).train())
        out = args.out or Path("runs") / f"{args.env}-{args.defense}{sa}-s{args.seed}"
        trainer = training.start(config, out, progress=progress, device=device)
    return report([{"run": str(trainer.run.path), **trainer.train()}])


def atla_ramp(config: TrainConfig, ramp: int | None) -> int:
    """--atla-ramp, by default a quarter of the post-warm-up steps (as --sa-ramp)."""
    resolved = config.resolved()
    return max(resolved.steps - resolved.warmup_steps, 0) // 4 if ramp is None else ramp


def report(summaries: list[dict]) -> int:
    """One JSON line per trained run."""
    for summary in summaries:
        print(json.dumps(summary))
    return 0
