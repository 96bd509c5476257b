"""trainer fit end to end: the CLI, resume = uninterrupted run, modes, bad datasets, non-finite stops, configs."""

from __future__ import annotations

import json
import shutil

import h5py
import pytest
import torch

from motionkit.fileio import reseal_h5
from motionkit.errors import ConfigError
from trainer import checkpoint
from trainer.cli import main
from trainer.config import TrainConfig, parse_override, resolve
from trainer.fit import Trainer, TrainingError
from trainer.synthetic import synthetic_dataset

torch.set_num_threads(1)

TINY = [
    "--config", "small_cpu", "--envs", "8",
    "--set", "ppo.num_steps_per_env=8", "--set", "policy.actor_hidden=[32]", "--set", "policy.critic_hidden=[32]",
    "--set", "amp.hidden=[32]", "--set", "train.disc_batch_size=64", "--set", "train.disc_updates=2",
    "--set", "env.rsi_prob=0.5", "--set", "env.threads=1", "--set", "amp.replay_capacity=1000",
]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    synthetic_dataset("bhl", d / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    synthetic_dataset("digit", d / "digit.h5", skills=("walk",))
    return d


def tiny_config(**train) -> TrainConfig:
    over = [TINY[i + 1] for i in range(len(TINY)) if TINY[i] == "--set"] + ["env.num_envs=8"]
    over += [f"train.{k}={json.dumps(v)}" for k, v in train.items()]
    return resolve("small_cpu", "bhl", over)


def tb_scalars(tb_dir) -> dict[str, dict[int, float]]:
    """tag -> {step: value} from the TensorBoard event files (TFRecord framing, Event protos); later wins."""
    import struct

    from tensorboardX.proto import event_pb2

    out: dict[str, dict[int, float]] = {}
    for f in sorted(tb_dir.glob("events.out.tfevents.*")):
        data, pos = f.read_bytes(), 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            ev = event_pb2.Event.FromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            for v in ev.summary.value:
                out.setdefault(v.tag, {})[ev.step] = v.simple_value
    return out


def params(path):
    ck = checkpoint.load(path)
    return ck, {**ck["ppo"]["actor_critic"], **{f"D.{k}": v for k, v in ck["amp"]["discriminator"].items()}}


def test_fit_resume_equals_uninterrupted_run(data, capsys):
    ds = str(data / "bhl.h5")
    full, part = data / "full", data / "part"
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "5", "--out", str(full)]) == 0
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "3", "--out", str(part)]) == 0
    out = capsys.readouterr().out
    assert "it     2" in out and "samples" not in out.split("it     0")[0].lower().replace("windows", "")
    ck3, _ = params(part)
    assert ck3["iteration"] == 3
    # a second start without --resume is refused
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "3", "--out", str(part)]) == 2
    assert main(["fit", ds, "--robot", "bhl", "--resume", "--iterations", "5", "--out", str(part)]) == 0
    ck_full, p_full = params(full)
    ck_part, p_part = params(part)
    assert ck_full["iteration"] == ck_part["iteration"] == 5
    for k in p_full:
        assert torch.equal(p_full[k], p_part[k]), k
    log_full = [json.loads(x) for x in (full / "log.jsonl").read_text().splitlines()]
    log_part = [json.loads(x) for x in (part / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log_part] == [0, 1, 2, 3, 4]
    for a, b in zip(log_full, log_part):
        assert a["task_reward"] == b["task_reward"] and a["style_reward"] == b["style_reward"]
    assert (part / "config.toml").is_file()
    # TensorBoard: every iteration's scalars, the resumed part included, equal to log.jsonl
    tb = tb_scalars(part / "tb")
    assert sorted(tb["task_reward"]) == [0, 1, 2, 3, 4]
    for r in log_part:
        assert tb["task_reward"][r["iteration"]] == pytest.approx(r["task_reward"], rel=1e-6)
        assert tb["style_reward"][r["iteration"]] == pytest.approx(r["style_reward"], rel=1e-6)
    # the policy check runs on the run directory
    assert main(["rollout", str(part), ds, "--envs", "4", "--steps", "20"]) == 0
    assert "policy rollout: iteration 5" in capsys.readouterr().out
    # resume may extend the run, not change how it trains
    assert main(["fit", ds, "--robot", "bhl", "--resume", "--set", "ppo.gamma=0.5", "--out", str(part)]) == 2
    assert "cannot change in a resumed run" in capsys.readouterr().err
    for change in ("reward.task.weight=0.5", "train.w_style=3"):  # a reward table key, and its pre-[reward] name
        assert main(["fit", ds, "--robot", "bhl", "--resume", "--set", change, "--out", str(part)]) == 2
        assert "cannot change in a resumed run" in capsys.readouterr().err


def test_bad_datasets_are_refused(data, tmp_path, capsys):
    # wrong robot
    assert main(["fit", str(data / "digit.h5"), "--robot", "bhl", *TINY, "--out", str(tmp_path / "r1")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "dataset is for robot 'digit', not 'bhl'" in err
    # missing field
    bad = tmp_path / "missing.h5"
    shutil.copy(data / "bhl.h5", bad)
    with h5py.File(bad, "a") as f:
        del f["qvel"]
    reseal_h5(bad)  # a deliberate edit: record its checksum
    assert main(["fit", str(bad), "--robot", "bhl", *TINY, "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing datasets ['qvel']" in err
    # not a dataset at all
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    assert main(["fit", str(junk), "--robot", "bhl", *TINY, "--out", str(tmp_path / "r3")]) == 2
    assert "not a readable HDF5 file" in capsys.readouterr().err
    assert not (tmp_path / "r1").exists()


def test_non_finite_stops_with_iteration_and_keeps_checkpoint(data, tmp_path):
    cfg = tiny_config(iterations=2, checkpoint_every=1)
    tr = Trainer(cfg, data / "bhl.h5", "bhl", tmp_path / "run")
    tr.run()
    good = checkpoint.latest(tmp_path / "run")
    assert good is not None and checkpoint.load(good)["iteration"] == 2
    with torch.no_grad():
        tr.actor_critic.actor[0].weight.fill_(float("nan"))
    tr.cfg.train.iterations = 4
    with pytest.raises(TrainingError) as e:
        tr.run()
    msg = str(e.value)
    assert "iteration 2" in msg and "non-finite" in msg and "last good checkpoint" in msg
    assert checkpoint.load(good)["iteration"] == 2  # untouched


@pytest.mark.parametrize("mode", ["nscd", "ss"])
def test_ablation_modes(data, mode):
    cfg = tiny_config(iterations=1, mode=mode)
    tr = Trainer(cfg, data / "bhl.h5", "bhl")
    assert tr.amp.discriminator.condition_dim == 0
    if mode == "ss":
        assert tr.env.layout.num_skills_obs == 0 and set(tr.skill_ids) == {0}
    else:
        assert tr.env.layout.num_skills_obs == 2
    stats = tr.run()
    assert len(stats) == 1


def test_mismatched_negatives(data):
    cfg = tiny_config(iterations=1)
    cfg.amp.mismatched_negatives = True
    tr = Trainer(cfg, data / "bhl.h5", "bhl")
    assert tr.amp.discriminator.condition_dim == 2
    st = tr.run()[0]
    assert "disc_acc_mismatch" in st.values


def test_config_resolution():
    cfg = resolve("small_cpu", "cassie", ["ppo.learning_rate=1e-3", "policy.actor_hidden=[64, 64]",
                                          "train.mode=nscd"])
    assert cfg.env.num_envs == 64 and cfg.policy.actor_hidden == (64, 64)  # small_cpu, then --set
    assert cfg.ppo.learning_rate == 1e-3 and cfg.train.mode == "nscd"
    assert cfg.reward.task.requires_contact  # trainer/configs/cassie.toml
    assert cfg.amp.logit_reg_weight == 0.01 and cfg.env.rsi_prob == 0.1  # paper.toml through `extends`
    assert cfg.amp.learning_rate == 1e-4 and resolve("paper", "bhl").amp.learning_rate == 1e-3  # small_cpu's weaker D
    assert not resolve("paper", "bhl").reward.task.requires_contact
    assert resolve("paper", None, ["reward.task.weight=0.5"]).reward.task.weight == 0.5
    with pytest.raises(ConfigError, match="unknown key ppo.learning_rat"):
        resolve("paper", None, ["ppo.learning_rat=1"])
    with pytest.raises(ConfigError, match="expected an integer"):
        resolve("paper", None, ["env.num_envs=1.5"])
    with pytest.raises(ConfigError, match="train.mode"):
        resolve("paper", None, ["train.mode=bogus"])
    assert parse_override("env.base_orientation=gravity") == ("env", "base_orientation", "gravity")
    text = resolve("paper").to_toml()
    import tomllib

    assert TrainConfig.from_dict(tomllib.loads(text)).to_dict() == resolve("paper").to_dict()


@pytest.mark.parametrize("robot", ["g1", "bhl", "cassie", "digit"])
def test_every_shipped_config_resolves(robot):
    from pathlib import Path

    import trainer

    names = sorted(p.stem for p in (Path(trainer.__file__).parent / "configs").glob("*.toml")
                   if p.stem not in ("g1", "bhl", "cassie", "digit"))  # robot overrides merge automatically
    assert {"paper", "small_cpu", "ec", "mt", "nscd", "ss_walk"} <= set(names)
    modes = {}
    for name in names:
        cfg = resolve(name, robot, [])
        modes[name] = (cfg.train.mode, cfg.reward.method)
    assert modes["nscd"] == ("nscd", "amp") and modes["ss_walk"] == ("ss", "amp")
    assert modes["ec"][1] == "ec" and modes["mt"][1] == "mt" and modes["paper"] == ("multi", "amp")


def _legacy_config(**train):
    """A configuration as stored before the [reward] section (issue 14): reward keys in [train]."""
    import tomllib

    raw = tomllib.loads(TrainConfig().to_toml())
    del raw["reward"]
    raw["env"]["task_reward_requires_contact"] = False
    raw["train"].update(reward="amp", w_style=2.0, w_task=1.0, w_energy=0.0, alive_bonus=0.0,
                        reg_weights=[0.0] * 4, reg_scales=[0.05, 0.1, 1e-4, 1.0], w_air_time=0.0,
                        air_time_target=0.0, mt_weights=[0.25, 0.1, 0.1, 0.1, 0.15, 0.1, 0.05, 0.05, 0.1],
                        mt_scales=[5.0, 5.0, 0.01, 2.0, 4.0, 5.0, 0.1, 1e-4, 2.0])
    raw["train"].update(train)
    return raw


def test_configs_of_earlier_versions_still_load():
    from trainer.config import validate
    from trainer.rewards.terms import exp_terms

    # AMP: the tracking weights an AMP run stored are not terms of its reward
    cfg = TrainConfig.from_dict(_legacy_config(w_style=1.5, reg_weights=[0.1, 0.0, 0.2, 0.0]), "checkpoint")
    assert cfg.reward.method == "amp" and cfg.reward.style.weight == 1.5 and not cfg.reward.uses_tracking
    assert [t.weight for _, t in exp_terms(cfg.reward.regularization)] == [0.1, 0.0, 0.2, 0.0]
    # EC: no style term
    cfg = TrainConfig.from_dict(_legacy_config(reward="ec", w_style=2.0, w_energy=0.2, alive_bonus=0.5), "checkpoint")
    assert (cfg.reward.method, cfg.reward.style.weight, cfg.reward.energy.weight, cfg.reward.alive.weight) == \
        ("ec", 0.0, 0.2, 0.5)
    # MT, checkpoints before the position/contact-force terms: 7 weights and scales; the new terms off
    raw = _legacy_config(reward="mt", mt_weights=[0.3, 0.1, 0.1, 0.2, 0.15, 0.1, 0.05],
                         mt_scales=[5.0, 5.0, 0.01, 4.0, 5.0, 0.1, 1e-4])
    raw["env"]["reference_tracking"] = True
    cfg = TrainConfig.from_dict(raw, "checkpoint")
    validate(cfg)
    terms = exp_terms(cfg.reward.tracking)
    assert [t.weight for _, t in terms] == [0.3, 0.1, 0.1, 0.0, 0.2, 0.15, 0.1, 0.05, 0.0]  # same reward
    assert [t.scale for _, t in terms][:3] == [5.0, 5.0, 0.01] and [t.scale for _, t in terms][4:8] == [4.0, 5.0, 0.1, 1e-4]
    assert cfg.reward.task.weight == 0.0 and cfg.reward.style.weight == 0.0 and cfg.reward.method == "mt"
    raw["train"]["mt_scales"] = [1.0, 2.0]  # inconsistent lengths are still refused
    with pytest.raises(ConfigError, match="9 values"):
        TrainConfig.from_dict(raw, "checkpoint")
    # Cassie's contact gate moved from [env] to [reward.task]
    assert TrainConfig.from_dict({"env": {"task_reward_requires_contact": True}}).reward.task.requires_contact


def test_shipped_checkpoint_config_loads_as_its_reward_table():
    """A checkpoint written before [reward] (the models/bhl of session 4, its config kept in tests/data as the
    checkpoint stored it and as its config.toml) reads as the same table; so does today's models/bhl; a config
    written today reads back unchanged."""
    import tomllib

    from motionkit.paths import PROJECT_ROOT

    data_dir = PROJECT_ROOT / "tests" / "data"
    old_ck = json.loads((data_dir / "legacy_bhl_checkpoint_config.json").read_text())
    assert "w_style" in old_ck["train"] and "reward" not in old_ck  # really the old format
    a = TrainConfig.from_dict(old_ck, "checkpoint")
    b = TrainConfig.from_dict(tomllib.loads((data_dir / "legacy_bhl_config.toml").read_text()))
    assert a.to_dict() == b.to_dict()
    old = old_ck["train"]
    assert a.reward.method == "amp" and a.reward.style.weight == old["w_style"] == 2.0
    assert a.reward.task.weight == old.get("w_task", 1.0) == 1.0
    assert TrainConfig.from_dict(tomllib.loads(a.to_toml())).to_dict() == a.to_dict()
    # the shipped model: its checkpoint's config and its config.toml are one table
    ck = checkpoint.load(PROJECT_ROOT / "models" / "bhl" / "latest.pt")
    c = TrainConfig.from_dict(ck["config"], "checkpoint")
    d = TrainConfig.from_dict(tomllib.loads((PROJECT_ROOT / "models" / "bhl" / "config.toml").read_text()))
    assert c.to_dict() == d.to_dict() and c.reward.method == "amp"
    assert TrainConfig.from_dict(tomllib.loads(c.to_toml())).to_dict() == c.to_dict()


def test_bf16_rollout_stores_float32_log_probs(data):
    """With rollout_dtype = bfloat16 the bf16 copy picks the actions, but the stored log-probabilities are the
    float32 policy's, so the first mini-batch's PPO ratio is 1 (it was off by the bf16 rounding)."""
    torch.manual_seed(0)
    tr = Trainer(tiny_config(rollout_dtype="bfloat16"), data / "bhl.h5", "bhl")
    tr.rollout()
    st = tr.ppo.storage
    T, N = st.log_prob.shape[:2]
    with torch.no_grad():
        dist = tr.actor_critic.distribution(st.obs.reshape(T * N, -1))
        lp = dist.log_prob(st.actions.reshape(T * N, -1)).sum(-1).reshape(T, N)
    ratio = torch.exp(lp - st.log_prob)
    assert torch.equal(ratio, torch.ones_like(ratio))
    # and the bf16 copy really differs from float32 (else this test would prove nothing)
    bf_actor = tr._bf16_actor_critic()[0]
    obs = st.obs[0]
    with torch.no_grad():
        m32 = tr.actor_critic.actor(tr.actor_critic.obs_normalizer(obs))
        m16 = bf_actor(tr.actor_critic.obs_normalizer(obs).to(torch.bfloat16)).float()
    assert (m32 - m16).abs().max() > 1e-5


def test_paper_sample_budget_per_robot():
    """paper.toml: about 120 M samples for every robot (IV-C), G1 in the paper's 4096 x 32 MJX layout; the
    sim-to-real terms only in the sim2real config."""
    for robot in ("bhl", "cassie", "digit", "g1"):
        cfg = resolve("paper", robot)
        per_iteration = cfg.env.num_envs * cfg.ppo.num_steps_per_env
        assert per_iteration == (131072 if robot == "g1" else 4096)
        assert 118e6 < per_iteration * cfg.train.iterations < 124e6
        assert not cfg.reward.uses_regularization and not cfg.domain_rand.enabled
        assert resolve("ec", robot).env.num_envs == cfg.env.num_envs  # baselines share the layout
    s2r = resolve("sim2real", "g1")
    assert s2r.reward.uses_regularization and s2r.domain_rand.enabled
    # a config extending paper keeps its own layout, [robots.g1] applies to paper.toml's own settings only
    assert resolve("small_cpu", "g1").env.num_envs == resolve("small_cpu", "bhl").env.num_envs


def test_init_starts_a_new_run_from_a_checkpoint(data, capsys):
    """--init: a fine-tune under another config takes over networks, optimisers, lr and the iteration count."""
    ds = str(data / "bhl.h5")
    src, ft = data / "init_src", data / "init_ft"
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "3", "--out", str(src)]) == 0
    ck, p_src = params(src)
    # the Trainer holds exactly the checkpoint's networks after init_from, under a config with another reward
    cfg = tiny_config()
    cfg.reward.air_time.weight, cfg.reward.air_time.target = 1.0, 0.4
    tr = Trainer(cfg, data / "bhl.h5", "bhl", None)
    tr.init_from(ck)
    assert tr.iteration == 3 and tr.wall_s == ck["wall_s"]
    assert tr.ppo.learning_rate == ck["ppo"]["learning_rate"]
    for k, v in tr.ppo.actor_critic.state_dict().items():
        assert torch.equal(v, ck["ppo"]["actor_critic"][k]), k
    for k, v in tr.amp.discriminator.state_dict().items():
        assert torch.equal(v, ck["amp"]["discriminator"][k]), k
    # the CLI: a new run directory that continues the iteration count and records its origin
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--init", str(src / "latest.pt"), "--set",
                 "reward.air_time.weight=1.0", "--set", "reward.air_time.target=0.4", "--iterations", "5",
                 "--out", str(ft)]) == 0
    rec = json.loads((ft / "init.json").read_text())
    import hashlib
    assert rec["iteration"] == 3 and rec["sha256"] == hashlib.sha256((src / "latest.pt").read_bytes()).hexdigest()
    log = [json.loads(x) for x in (ft / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [3, 4]
    assert "[reward.air_time]\nweight = 1.0\ntarget = 0.4" in (ft / "config.toml").read_text()
    assert checkpoint.load(ft)["iteration"] == 5
    capsys.readouterr()
    # refused: with --resume, and into networks of another size (one line, exit 2)
    assert main(["fit", ds, "--robot", "bhl", "--resume", "--init", str(src), "--out", str(src)]) == 2
    assert "--init" in capsys.readouterr().err
    bad = [a if a != "policy.actor_hidden=[32]" else "policy.actor_hidden=[16]" for a in TINY]
    assert main(["fit", ds, "--robot", "bhl", *bad, "--init", str(src), "--iterations", "4",
                 "--out", str(data / "init_bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert "do not fit this config" in err and len(err.splitlines()) == 1


def test_init_with_a_fresh_discriminator_takes_another_window(data, tmp_path, capsys):
    """--init --fresh-discriminator: the policy side from the checkpoint, a new discriminator for a dataset with
    another AMP window; without the flag that dataset is refused in one line naming the flag."""
    ds3 = str(data / "bhl.h5")
    ds5 = tmp_path / "bhl_h5.h5"
    synthetic_dataset("bhl", ds5, features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"), history=5)
    src = tmp_path / "src"
    assert main(["fit", ds3, "--robot", "bhl", *TINY, "--iterations", "2", "--out", str(src)]) == 0
    capsys.readouterr()
    assert main(["fit", str(ds5), "--robot", "bhl", *TINY, "--init", str(src), "--iterations", "3",
                 "--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--fresh-discriminator" in err and len(err.splitlines()) == 1
    assert main(["fit", ds3, "--robot", "bhl", *TINY, "--fresh-discriminator", "--iterations", "3",
                 "--out", str(tmp_path / "no_init")]) == 2  # the flag needs --init
    ck, _ = params(src)
    tr = Trainer(tiny_config(), ds5, "bhl", None)
    before = {k: v.clone() for k, v in tr.amp.discriminator.state_dict().items()}
    tr.init_from(ck, fresh_discriminator=True)
    assert tr.iteration == 2
    for k, v in tr.ppo.actor_critic.state_dict().items():
        assert torch.equal(v, ck["ppo"]["actor_critic"][k]), k
    for k, v in tr.amp.discriminator.state_dict().items():  # untouched: this run's own new network
        assert torch.equal(v, before[k]), k
    assert tr.amp.replay_buffer.size == 0
    ft = tmp_path / "ft"
    assert main(["fit", str(ds5), "--robot", "bhl", *TINY, "--init", str(src), "--fresh-discriminator",
                 "--iterations", "4", "--out", str(ft)]) == 0
    assert json.loads((ft / "init.json").read_text())["fresh_discriminator"] is True
    assert checkpoint.load(ft)["iteration"] == 4


def test_ship_from_a_checkpoint_of_the_run(data, tmp_path):
    """trainer ship RUN/checkpoints/ckpt_N.pt finds the run's config.toml and log.jsonl (curves)."""
    from trainer.export.ship import ship

    ds = str(data / "bhl.h5")
    run = tmp_path / "run"
    assert main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "2", "--set", "train.checkpoint_every=1",
                 "--out", str(run)]) == 0
    ck = sorted((run / "checkpoints").glob("ckpt_*.pt"))[0]
    out = ship(ck, tmp_path / "shipped", episodes=1, rollout_steps=10)
    assert (out / "config.toml").read_text() == (run / "config.toml").read_text()  # no --resume: one config
    assert (out / "curves.png").stat().st_size > 0 and (out / "eval" / "eval.md").is_file()
    assert checkpoint.load(out / "latest.pt")["iteration"] == checkpoint.load(ck)["iteration"]
    assert (out / "export" / "policy.onnx").stat().st_size > 0 and (out / "export" / "policy.onnx.json").is_file()


def test_discriminator_restart_on_a_longer_window_in_one_run(data, tmp_path, capsys):
    """amp.restart_iteration / amp.restart_history: at that iteration a new discriminator on longer windows; the
    checkpoints before hold the dataset's window, the ones after the new one (and say so in their config, so
    rollout and resume rebuild it); a run resumed across the restart equals the uninterrupted one."""
    ds = str(data / "bhl.h5")
    restart = [*TINY, "--set", "amp.restart_iteration=2", "--set", "amp.restart_history=5",
               "--set", "train.checkpoint_every=1", "--set", "train.keep_checkpoints=5"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["fit", ds, "--robot", "bhl", *restart, "--iterations", "4", "--out", str(full)]) == 0
    assert "a new discriminator on 5-step windows (was 3" in capsys.readouterr().out
    from motionkit.dataset import read_dataset

    src = read_dataset(ds)
    F, S = src.feature_dim, src.num_skills
    cks = {n: checkpoint.load(full / "checkpoints" / f"ckpt_{n:07d}.pt") for n in (2, 3, 4)}
    d_in = {n: ck["amp"]["discriminator"]["trunk.0.weight"].shape[1] for n, ck in cks.items()}
    assert src.history == 3 and d_in == {2: 3 * F + S, 3: 5 * F + S, 4: 5 * F + S}
    assert [cks[n]["config"]["amp"]["history"] for n in (2, 3, 4)] == [0, 5, 5]
    assert checkpoint.load_resume(full)["replay"]["size"] == 2 * 8 * 8  # two rollouts since the restart
    # resumed from the checkpoint at the restart iteration (before it): the same run
    assert main(["fit", ds, "--robot", "bhl", *restart, "--iterations", "2", "--out", str(part)]) == 0
    assert main(["fit", ds, "--robot", "bhl", "--resume", "--iterations", "4", "--out", str(part)]) == 0
    _, p_full = params(full)
    _, p_part = params(part)
    for k in p_full:
        assert torch.equal(p_full[k], p_part[k]), k
    # a post-restart run directory works with the tools that rebuild its discriminator
    assert main(["rollout", str(full), ds, "--envs", "4", "--steps", "12"]) == 0
    # an --init from a checkpoint past the restart iteration is refused: the restart would never happen
    assert main(["fit", ds, "--robot", "bhl", *restart, "--init", str(full), "--iterations", "6",
                 "--out", str(tmp_path / "late")]) == 2
    assert "would never happen" in capsys.readouterr().err
