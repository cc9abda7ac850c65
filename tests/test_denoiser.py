"""AED / VAED denoisers: reconstruction, white-box autograd, the VAE objective, persistence, CLI errors."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tirl.agent.sac import SAC
from tirl.attacks import Attack, Victim, make_attack
from tirl.checkpoint import read_json, write_json
from tirl.cli import main
from tirl.denoiser import (DenoiserConfig, fit_denoiser, load_denoiser, perturb, reconstruction_errors, replay_states,
                           resolve, save_denoiser, split_states, train_denoiser, variant)
from tirl.errors import UsageError
from tirl.run import RunDir, TrainConfig, load_agent, method_name
from tirl.transforms import Identity
from tirl.transforms.denoise import AE, VAE, make_denoiser

EPS = 0.3  # the paper's InvertedPendulum denoiser eps
FAST = dict(max_states=6000, holdout=500, epochs=30, refresh_every=15, batch_size=64)


@pytest.fixture(scope="module")
def run_copy(trained_pendulum, tmp_path_factory) -> Path:
    """A private copy of the trained undefended pendulum run (config + newest checkpoint), to write into."""
    src, dst = trained_pendulum("none"), tmp_path_factory.mktemp("run") / "ip-none"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("tb", "denoisers", "attackers"))
    return dst


@pytest.fixture(scope="module")
def trained_ae(run_copy: Path):
    """A small AE trained on Min Q perturbations, saved in the run as denoisers/ae.pt."""
    return train_denoiser(run_copy, DenoiserConfig(kind="ae", eps=EPS, **FAST), progress=False)


def victims(transform, dim: int = 4) -> tuple[Victim, Victim]:
    """White- and gray-box views of one untrained agent protected by transform."""
    agent = SAC(dim, 1, Identity())
    return tuple(Victim(agent.actor, agent.critic, transform, threat=t) for t in ("white", "gray"))


def test_reconstruction_error_falls_below_the_perturbation_on_pendulum(run_copy: Path, trained_ae) -> None:
    agent, normalizer, _ = load_agent(run_copy)
    _, heldout = split_states(replay_states(run_copy), normalizer, DenoiserConfig(eps=EPS, **FAST))
    victim = Victim(agent.actor, agent.critic, agent.transform, threat="white")
    s_tilde = make_attack("min-q", EPS, seed=1)(victim, heldout)
    with torch.no_grad():
        denoised = (trained_ae.denoiser(s_tilde) - heldout).norm(dim=-1).mean()
    perturbation = (s_tilde - heldout).norm(dim=-1).mean()
    # the 4-D pendulum states are thick relative to eps and PGD's s~ - s is nearly unpredictable from s~, so
    # only part of the perturbation is removable here; an identity map or an untrained AE scores >= 1
    assert perturbation > 0.5 * EPS
    assert denoised < 0.95 * perturbation, (float(denoised), float(perturbation))
    held = trained_ae.metrics["heldout"]
    assert held["denoised_l2"] < 0.95 * held["perturbation_l2"]


def curve(n: int, dim: int = 16) -> torch.Tensor:
    """States on a smooth closed 1-D curve in R^dim (a fixed linear image of (cos t, sin t, cos 2t, sin 2t))."""
    t = torch.rand(n, 1, generator=torch.Generator().manual_seed(n)) * 2 * math.pi
    features = torch.cat([torch.cos(t), torch.sin(t), torch.cos(2 * t), torch.sin(2 * t)], dim=1)
    return features @ torch.randn(4, dim, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("kind", ["ae", "vae"])
def test_denoiser_removes_most_of_a_perturbation_off_a_thin_manifold(kind: str) -> None:
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    clean, heldout = curve(4000), curve(500)
    attack, victim = [make_attack("random", EPS, seed=0)], victims(Identity(), 16)[0]
    config = DenoiserConfig(kind=kind, epochs=30, refresh_every=5, batch_size=64)
    denoiser, log = fit_denoiser(config, victim, attack, clean, gen, progress=False)
    assert ("kl" in log) == (kind == "vae")
    errors = reconstruction_errors(denoiser, heldout, perturb(attack, victim, heldout, 0.0, 4096, gen))
    assert errors["denoised_l2"] < 0.5 * errors["perturbation_l2"], errors


def vjp(f, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    x = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(f(x), x, v)
    return g


@pytest.mark.parametrize("kind", ["ae", "vae"])
def test_white_box_gradient_is_autograd_through_the_denoiser(kind: str) -> None:
    torch.manual_seed(0)
    denoiser = make_denoiser(kind, 4).eval().requires_grad_(False)
    white, gray = victims(denoiser)
    s = torch.randn(64, 4)
    target = torch.tanh(white.mean(s)[0]).detach()

    def grad(victim: Victim, x: torch.Tensor) -> torch.Tensor:
        """d/dx of an Action Diff (MSE) plus Min Q objective, through what the victim's threat model allows."""
        x = x.clone().requires_grad_(True)
        action = torch.tanh(victim.mean(x)[0])
        objective = ((action - target) ** 2).sum() - victim.q(s, action).sum()
        return torch.autograd.grad(objective, x)[0]

    s_tilde = s + 0.1 * torch.randn_like(s)
    g_white, g_gray = grad(white, s_tilde), grad(gray, s_tilde)
    assert g_white.abs().sum() > 0
    assert not torch.allclose(g_white, g_gray, atol=1e-6)
    # chain rule: the white gradient is J_D(s~)^T times the policy gradient taken at D(s~) (not straight-through)
    at_denoised = grad(gray, denoiser(s_tilde))
    assert torch.allclose(g_white, vjp(denoiser, s_tilde, at_denoised), atol=1e-6)
    assert not torch.allclose(g_white, at_denoised, atol=1e-6)


@pytest.mark.parametrize("name", ["min-q", "action-diff"])
def test_white_and_gray_box_attacks_differ_through_a_denoiser(name: str) -> None:
    torch.manual_seed(0)
    denoiser = make_denoiser("ae", 4).eval().requires_grad_(False)
    white, gray = victims(denoiser)
    s = torch.randn(256, 4)
    a_white = make_attack(name, EPS, seed=0)(white, s)
    a_gray = make_attack(name, EPS, seed=0)(gray, s)
    assert (a_white - s).abs().max() <= EPS + 1e-5
    assert not torch.allclose(a_white, a_gray)


def vae_with_spread_posterior(beta: float) -> VAE:
    torch.manual_seed(0)
    vae = VAE(4, beta=beta)
    for head in (vae.mu, vae.logvar):
        torch.nn.init.normal_(head.weight, std=0.5)
    return vae


def test_vae_loss_carries_the_kl_term_weighted_by_beta() -> None:
    s = torch.randn(128, 4)
    s_tilde = s + 0.1 * torch.randn_like(s)
    vae = vae_with_spread_posterior(1e-4)
    losses = {}
    for beta in (1e-4, 0.5):
        vae.beta = beta
        torch.manual_seed(1)
        losses[beta], parts = vae.objective(s_tilde, s)
    assert parts["kl"] > 0.1
    assert torch.allclose(losses[0.5] - losses[1e-4], (0.5 - 1e-4) * parts["kl"], rtol=1e-4)
    assert torch.allclose(losses[0.5], parts["recon"] + 0.5 * parts["kl"])


def test_vae_kl_matches_torch_distributions() -> None:
    mu, logvar = torch.randn(16, 32), torch.randn(16, 32)
    q = torch.distributions.Normal(mu, (0.5 * logvar).exp())
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    assert torch.allclose(VAE.kl(mu, logvar), torch.distributions.kl_divergence(q, p).sum(-1), atol=1e-5)


def test_vae_evaluates_the_latent_mean_deterministically() -> None:
    vae = vae_with_spread_posterior(1e-4)
    s = torch.randn(32, 4)
    assert torch.equal(vae(s), vae(s))
    assert torch.equal(vae(s), vae.decoder(vae.posterior(s)[0]))
    torch.manual_seed(0)
    first = vae.objective(s, s)[0]
    assert not torch.equal(first, vae.objective(s, s)[0])  # training samples z


def test_defaults_follow_the_paper() -> None:
    ae, vae = AE(11), VAE(11)
    assert [m.out_features for m in ae.encoder if isinstance(m, torch.nn.Linear)] == [64, 32, 32]
    assert [m.out_features for m in ae.decoder if isinstance(m, torch.nn.Linear)] == [64, 11]
    assert vae.beta == 1e-4 and vae.mu.out_features == 32
    assert DenoiserConfig().attack == "min-q" and DenoiserConfig().lr == 3e-4 and DenoiserConfig().batch_size == 512


class Shift(Attack):
    """A fake attack: s + sign * eps, to see which rows each attack got."""

    def __init__(self, eps: float, sign: float):
        super().__init__(eps)
        self.sign = sign

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        return s + self.sign * self.eps


def test_perturb_keeps_a_clean_fraction_and_alternates_mixed_attacks() -> None:
    s = torch.randn(1000, 3)
    out = perturb([Shift(0.1, 1.0), Shift(0.1, -1.0)], victims(Identity(), 3)[0], s, 0.5, 100,
                  torch.Generator().manual_seed(0))
    shift = (out - s).mean(-1)
    assert int((shift == 0).sum()) == 500
    assert int((shift > 0.09).sum()) == 300 and int((shift < -0.09).sum()) == 200


def test_save_load_round_trip_is_identical_and_weights_only(tmp_path: Path) -> None:
    for denoiser in (AE(4), vae_with_spread_posterior(3e-3)):
        path = tmp_path / f"{denoiser.kind}.pt"
        save_denoiser(path, denoiser, {"kind": denoiser.kind, "dim": 4, "beta": getattr(denoiser, "beta", None),
                                       "env_id": "InvertedPendulum-v5"})
        torch.load(path, weights_only=True)
        loaded = load_denoiser(tmp_path, str(path))
        s = torch.randn(64, 4)
        assert type(loaded) is type(denoiser) and not loaded.training
        assert torch.equal(loaded(s), denoiser.eval()(s))
        assert all(not p.requires_grad for p in loaded.parameters())
        assert torch.equal(load_denoiser(tmp_path, path.name)(s), loaded(s))  # relative to the run


def test_trained_denoisers_load_by_defense_name(run_copy: Path, trained_ae) -> None:
    vae = train_denoiser(run_copy, DenoiserConfig(kind="vae", eps=EPS, **{**FAST, "epochs": 2}), progress=False)
    s = torch.randn(16, 4)
    assert torch.equal(load_denoiser(run_copy, "aed")(s), trained_ae.denoiser(s))
    assert torch.equal(load_denoiser(run_copy, "vaed")(s), vae.denoiser(s))
    assert load_denoiser(run_copy, "vaed").beta == 1e-4
    assert read_json(run_copy / "denoisers" / "vae.json")["config"]["eps"] == EPS


@pytest.mark.parametrize("defense, options, file, label", [
    ("aed", {}, "denoisers/ae.pt", "SAC-TIRL-AED"),
    ("vaed", {"clean_fraction": 0.5, "attack": "action-diff"},
     "denoisers/vae[attack=action-diff,clean_fraction=0.5].pt", "SAC-TIRL-VAED[attack=action-diff,clean_fraction=0.5]"),
])
def test_a_denoisers_settings_name_its_file_and_row(tmp_path: Path, defense: str, options: dict, file: str,
                                                     label: str) -> None:
    name = variant(defense, options)
    assert resolve(tmp_path, name) == tmp_path / file
    assert method_name(TrainConfig(env_id="InvertedPendulum-v5"), name) == label


def test_load_rejects_missing_and_foreign_files(run_copy: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no denoiser"):
        load_denoiser(tmp_path, "aed")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(UsageError, match="not a tirl denoiser"):
        load_denoiser(tmp_path, "other.pt")
    save_denoiser(tmp_path / "hopper.pt", AE(4), {"kind": "ae", "dim": 4, "beta": None, "env_id": "Hopper-v5"})
    with pytest.raises(UsageError, match="trained for Hopper-v5"):
        load_denoiser(run_copy, str(tmp_path / "hopper.pt"))


def run_without_states(run: Path, tmp_path: Path) -> Path:
    """A copy of run whose checkpoint holds no replay buffer."""
    out = tmp_path / "no-states"
    rd = RunDir(run)
    state, _ = rd.load_state()
    RunDir(out).write_config(rd.config())
    RunDir(out).save_checkpoint(1, state, None)
    return out


def bdr_run(run: Path, tmp_path: Path) -> Path:
    """A copy of run relabelled as trained with BDR (BDR has no weights, so the checkpoint still loads)."""
    out = tmp_path / "bdr"
    shutil.copytree(run, out, ignore=shutil.ignore_patterns("denoisers"))
    config = read_json(out / "config.json")
    write_json(out / "config.json", {**config, "defense": "bdr"})
    return out


@pytest.mark.parametrize("args, message", [
    (["--kind", "gan"], "unknown denoiser kind 'gan'"),
    (["--eps", "-0.1"], "--eps must be a finite number >= 0"),
    (["--eps", "nan"], "--eps must be a finite number >= 0"),
    (["--attack", "pa-ad"], "unknown denoiser training attack"),
    (["--epochs", "0"], "--epochs must be >= 1"),
])
def test_cli_bad_flags_exit_2_with_one_line(run_copy: Path, capsys, args: list[str], message: str) -> None:
    assert main(["denoiser", "train", str(run_copy), *args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tirl: error: ") and message in err


@pytest.mark.parametrize("make, message", [
    (lambda run, tmp: run_without_states(run, tmp), "no stored replay states"),
    (lambda run, tmp: tmp / "missing", "not a tirl run directory"),
    (lambda run, tmp: bdr_run(run, tmp), "trained with defense 'bdr'"),
])
def test_cli_bad_runs_exit_2_with_one_line(run_copy: Path, tmp_path: Path, capsys, make, message: str) -> None:
    assert main(["denoiser", "train", str(make(run_copy, tmp_path)), "--no-progress", "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_process_exit_code_is_2(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "tirl.cli", "denoiser", "train", str(tmp_path), "--kind", "x"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
