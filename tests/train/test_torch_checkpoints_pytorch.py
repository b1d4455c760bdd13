"""`cict import-torch` / `cict export-torch` against the original's architectures built in
PyTorch here (the module names and layer tables of the original release and the paper's
appendix): G's output, D's logits, the condition vector and position / velocity /
acceleration (velocity from torch.autograd as the original computes it) equal PyTorch's.
Skipped without PyTorch (``pip install -e '.[torch]'``)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")
nn = torch.nn
F = torch.nn.functional

import cict_jax  # noqa: E402
from cict_jax import cli  # noqa: E402
from cict_jax import config as config_lib  # noqa: E402
from cict_jax.models import trajectory_api as traj  # noqa: E402
from cict_jax.pipeline import torch_weights  # noqa: E402
from cict_jax.pipeline.models import discriminator_model, generator_model  # noqa: E402
from cict_jax.train.torch_checkpoints import export_torch  # noqa: E402

# ---------------------------------------------------------------------------------------------
# The original's modules (pix2pix G and D, ModelGRU), with a width factor for cheap tests
# ---------------------------------------------------------------------------------------------


class UNetDown(nn.Module):
    def __init__(self, in_size, out_size, normalize=True, dropout=0.0):
        super().__init__()
        layers = [nn.Conv2d(in_size, out_size, 4, 2, 1, bias=False)]
        if normalize:
            layers.append(nn.InstanceNorm2d(out_size))
        layers.append(nn.LeakyReLU(0.2))
        if dropout:
            layers.append(nn.Dropout(dropout))
        self.model = nn.Sequential(*layers)

    def forward(self, x):
        return self.model(x)


class UNetUp(nn.Module):
    def __init__(self, in_size, out_size, dropout=0.0):
        super().__init__()
        layers = [nn.ConvTranspose2d(in_size, out_size, 4, 2, 1, bias=False),
                  nn.InstanceNorm2d(out_size), nn.ReLU(inplace=True)]
        if dropout:
            layers.append(nn.Dropout(dropout))
        self.model = nn.Sequential(*layers)

    def forward(self, x, skip):
        return torch.cat((self.model(x), skip), 1)


class GeneratorUNet(nn.Module):
    def __init__(self, in_channels=6, out_channels=1, w=64):
        super().__init__()
        self.down1 = UNetDown(in_channels, w, normalize=False)
        self.down2 = UNetDown(w, 2 * w)
        self.down3 = UNetDown(2 * w, 4 * w)
        self.down4 = UNetDown(4 * w, 8 * w, dropout=0.5)
        self.down5 = UNetDown(8 * w, 8 * w, dropout=0.5)
        self.down6 = UNetDown(8 * w, 8 * w, dropout=0.5)
        self.down7 = UNetDown(8 * w, 8 * w, normalize=False, dropout=0.5)
        self.up1 = UNetUp(8 * w, 8 * w, dropout=0.5)
        self.up2 = UNetUp(16 * w, 8 * w, dropout=0.5)
        self.up3 = UNetUp(16 * w, 8 * w, dropout=0.5)
        self.up4 = UNetUp(16 * w, 4 * w)
        self.up5 = UNetUp(8 * w, 2 * w)
        self.up6 = UNetUp(4 * w, w)
        self.final = nn.Sequential(nn.Upsample(scale_factor=2), nn.ZeroPad2d((1, 0, 1, 0)),
                                   nn.Conv2d(2 * w, out_channels, 4, padding=1), nn.Tanh())

    def forward(self, x):
        d = [x]
        for i in range(1, 8):
            d.append(getattr(self, f"down{i}")(d[-1]))
        u = self.up1(d[7], d[6])
        for i in range(2, 7):
            u = getattr(self, f"up{i}")(u, d[7 - i])
        return self.final(u)


class Discriminator(nn.Module):
    def __init__(self, in_channels=7, w=64):
        super().__init__()

        def block(in_filters, out_filters, normalization=True):
            layers = [nn.Conv2d(in_filters, out_filters, 4, stride=2, padding=1)]
            if normalization:
                layers.append(nn.InstanceNorm2d(out_filters))
            layers.append(nn.LeakyReLU(0.2, inplace=True))
            return layers

        self.model = nn.Sequential(
            *block(in_channels, w, normalization=False), *block(w, 2 * w),
            *block(2 * w, 4 * w), *block(4 * w, 8 * w),
            nn.ZeroPad2d((1, 0, 1, 0)), nn.Conv2d(8 * w, 1, 4, padding=1, bias=False))

    def forward(self, img_a, img_b):
        return self.model(torch.cat((img_a, img_b), 1))


class CNN(nn.Module):
    def __init__(self, widths=(64, 128, 256, 256)):
        super().__init__()
        a, b, c, d = widths
        self.conv1 = nn.Conv2d(1, a, 5, stride=3, padding=2)
        self.conv2 = nn.Conv2d(a, b, 5, stride=4, padding=2)
        self.conv3 = nn.Conv2d(b, c, 3, stride=2, padding=1)
        self.conv4 = nn.Conv2d(c, d, 3, stride=2, padding=1)
        self.bn1, self.bn2, self.bn3 = nn.BatchNorm2d(a), nn.BatchNorm2d(b), nn.BatchNorm2d(c)
        self.out = d

    def forward(self, x):  # the batch norms are defined and never applied, as in the original
        x = F.max_pool2d(F.leaky_relu(self.conv1(x)), 2, 2)
        x = F.max_pool2d(F.leaky_relu(self.conv2(x)), 2, 2)
        x = F.max_pool2d(F.leaky_relu(self.conv3(x)), 2, 2)
        x = F.leaky_relu(self.conv4(x))
        return x.view(-1, self.out)


class MLP(nn.Module):
    def __init__(self, input_dim=258, widths=(512, 512, 512, 256)):
        super().__init__()
        dims = (input_dim, *widths, 2)
        for i in range(5):
            setattr(self, f"linear{i + 1}", nn.Linear(dims[i], dims[i + 1]))

    def forward(self, x, t, v0):
        x = torch.cat([x, t, v0], dim=1)
        x = torch.tanh(self.linear1(x))
        x = torch.tanh(self.linear2(x))
        x = torch.tanh(self.linear3(x))
        x = torch.cos(self.linear4(x))
        return self.linear5(x)


class ModelGRU(nn.Module):
    def __init__(self, hidden=256, layers=3, conv=(64, 128, 256, 256), head=(512, 512, 512, 256)):
        super().__init__()
        self.cnn = CNN(conv)
        self.gru = nn.GRU(conv[-1], hidden, num_layers=layers, batch_first=True, dropout=0.2)
        self.mlp = MLP(hidden + 2, head)

    def condition(self, maps):
        b, k, h, w = maps.shape
        x = self.cnn(maps.reshape(b * k, 1, h, w)).reshape(b, k, -1)
        x, _ = self.gru(x)
        return F.leaky_relu(x[:, -1])

    def forward(self, maps, t, v0):
        return self.mlp(self.condition(maps), t, v0)


def numpy_state(module):
    return {k: v.detach().numpy() for k, v in module.state_dict().items()}


def randomise(module, seed, scale=None):
    """Weights of trained-network size (PyTorch's defaults, or normal * scale), and the
    batch norms' entries away from their initial values (they must not matter)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, value in module.state_dict().items():
            if value.dtype.is_floating_point and (scale is not None or ".bn" in name):
                value.copy_(torch.randn(value.shape, generator=gen) * (scale or 1.0) + 0.5)
    return module.eval()


def max_relative_error(ours, reference):
    ours, reference = np.asarray(ours, np.float64), np.asarray(reference, np.float64)
    return float(np.max(np.abs(ours - reference)) / np.max(np.abs(reference)))


def small_trajectory_config(**changes):
    base = dict(num_frames=3, conv_features=(8, 16, 32, 32), gru_layers=2, gru_hidden=32,
                head_hidden=(64, 64, 64), basis_width=32)
    return config_lib.TrajectoryConfig(**{**base, **changes})


def torch_trajectory(config, seed=0):
    torch.manual_seed(seed)
    model = ModelGRU(config.gru_hidden, config.gru_layers, config.conv_features,
                     (*config.head_hidden, config.basis_width))
    return randomise(model, seed)


def torch_kinematics(model, maps, v0, times):
    """Position, velocity and acceleration (m, m/s, m/s^2) as the original computes them:
    t enters as t / 3, v0 raw; velocity = (25 / 3) d out / d t_in by autograd."""
    b, n = times.shape
    r = model.condition(maps).repeat_interleave(n, 0)
    t_in = (times.reshape(-1, 1) / 3.0).requires_grad_(True)
    out = model.mlp(r, t_in, v0.repeat_interleave(n, 0).reshape(-1, 1))
    first = [torch.autograd.grad(out[:, i].sum(), t_in, create_graph=True)[0] for i in range(2)]
    second = [torch.autograd.grad(first[i].sum(), t_in, retain_graph=True)[0] for i in range(2)]
    cat = lambda parts: torch.cat(parts, 1).reshape(b, n, 2).detach().numpy()
    return (25.0 * out.reshape(b, n, 2).detach().numpy(), 25.0 / 3.0 * cat(first),
            25.0 / 9.0 * cat(second))


def trajectory_inputs(config, batch=2, seed=0):
    rng = np.random.default_rng(seed)
    maps = rng.uniform(-1, 1, (batch, config.num_frames, config.map_height, config.map_width))
    v0 = rng.uniform(0.0, 12.0, batch)
    times = np.tile(np.array([0.1, 0.7, 1.5, 2.9]), (batch, 1))
    return maps.astype(np.float32), v0.astype(np.float32), times.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The modules above are the original's
# ---------------------------------------------------------------------------------------------


def test_the_pytorch_modules_have_the_originals_state_dicts():
    """Entry counts and sizes of the original's three state dicts (its release's files)."""
    for module, entries, values in ((GeneratorUNet(), 15, 41_820_161),
                                    (Discriminator(), 9, 2_768_832),
                                    (ModelGRU(), 45, 3_067_653)):
        state = module.state_dict()
        assert len(state) == entries
        assert sum(v.numel() for v in state.values()) == values


# ---------------------------------------------------------------------------------------------
# Numerical equality with PyTorch
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("width", [8, 64])
def test_generator_output_equals_pytorchs(width):
    config = config_lib.IntentionConfig(generator_features=width)
    torch.manual_seed(width)
    model = GeneratorUNet(w=width).eval()
    params = torch_weights.generator_params_from_torch(numpy_state(model), config)
    rng = np.random.default_rng(1)
    camera, route = (rng.uniform(-1, 1, (2, 128, 256, 3)).astype(np.float32) for _ in range(2))
    with torch.no_grad():
        x = torch.from_numpy(np.concatenate([camera, route], -1).transpose(0, 3, 1, 2).copy())
        expected = model(x).numpy().transpose(0, 2, 3, 1)
    ours = generator_model(config).apply({"params": params}, camera, route)
    error = max_relative_error(ours, expected)
    print(f"G width {width}: max |ours - torch| / max |torch| = {error:.2e}")
    assert error < 1e-4


def test_discriminator_logits_equal_pytorchs():
    config = config_lib.IntentionConfig(discriminator_features=8)
    torch.manual_seed(3)
    model = Discriminator(w=8).eval()
    params = torch_weights.discriminator_params_from_torch(numpy_state(model), config)
    rng = np.random.default_rng(2)
    intention = rng.uniform(-1, 1, (2, 128, 256, 1)).astype(np.float32)
    camera, route = (rng.uniform(-1, 1, (2, 128, 256, 3)).astype(np.float32) for _ in range(2))
    nchw = lambda a: torch.from_numpy(a.transpose(0, 3, 1, 2).copy())
    with torch.no_grad():
        expected = model(nchw(intention), nchw(np.concatenate([camera, route], -1)))
    ours = discriminator_model(config).apply({"params": params}, intention, camera, route)
    error = max_relative_error(ours, expected.numpy().transpose(0, 2, 3, 1))
    print(f"D: max relative error {error:.2e}")
    assert error < 1e-4


@pytest.mark.parametrize("units", [{}, {"max_speed": 1.0}, {"max_t": 2.0, "max_dist": 40.0}])
def test_trajectory_equals_pytorchs_in_every_unit_convention(units):
    """The condition, and position / velocity / acceleration at several times, equal the
    original's, whatever this config's time, distance and speed scales."""
    config = small_trajectory_config(**units)
    model = torch_trajectory(config)
    params, dropped = torch_weights.trajectory_params_from_torch(numpy_state(model), config)
    assert dropped == sorted(k for k in model.state_dict() if k.startswith("cnn.bn"))
    maps, v0, times = trajectory_inputs(config)
    condition = traj.encode(params, jnp.asarray(maps), jnp.asarray(v0), config)
    with torch.no_grad():
        r = model.condition(torch.from_numpy(maps)).numpy()
    r_error = max_relative_error(condition[:, :config.gru_hidden], r)
    np.testing.assert_allclose(condition[:, config.gru_hidden], v0 / config.max_speed, rtol=1e-6)
    kin = jax.vmap(lambda c, t: traj.kinematics(params, c, t, config, order=2))(
        condition, jnp.asarray(times))
    expected = torch_kinematics(model, torch.from_numpy(maps), torch.from_numpy(v0),
                                torch.from_numpy(times))
    errors = [max_relative_error(ours, ref) for ours, ref in
              zip((kin.position, kin.velocity, kin.acceleration), expected, strict=True)]
    print(f"trajectory {units}: condition {r_error:.2e}, position / velocity / acceleration "
          + " / ".join(f"{e:.2e}" for e in errors))
    assert max([r_error, *errors]) < 1e-4


def test_paper_size_trajectory_model_equals_pytorchs():
    config = config_lib.TrajectoryConfig()
    model = torch_trajectory(config, seed=5)
    params, dropped = torch_weights.trajectory_params_from_torch(numpy_state(model), config)
    assert len(dropped) == 15 and traj.num_params(params) == 3_065_858
    maps, v0, times = trajectory_inputs(config, batch=1)
    condition = traj.encode(params, jnp.asarray(maps), jnp.asarray(v0), config)
    kin = traj.kinematics(params, condition[0], jnp.asarray(times[0]), config, order=2)
    position, velocity, acceleration = torch_kinematics(
        model, torch.from_numpy(maps), torch.from_numpy(v0), torch.from_numpy(times))
    errors = [max_relative_error(a, b[0]) for a, b in zip(
        (kin.position, kin.velocity, kin.acceleration), (position, velocity, acceleration),
        strict=True)]
    print("paper-size trajectory: position / velocity / acceleration "
          + " / ".join(f"{e:.2e}" for e in errors))
    assert max(errors) < 1e-4


# ---------------------------------------------------------------------------------------------
# The command: files, wrappers, checkpoints every loader reads, errors, export
# ---------------------------------------------------------------------------------------------

TINY = config_lib.preset("tiny")


def tiny_files(tmp_path, wrap=True):
    """g.pth, d.pth and model.pth of the tiny preset's sizes; the trajectory model saved the
    way DataParallel training scripts often save it."""
    torch.manual_seed(11)
    g = GeneratorUNet(w=TINY.intention.generator_features).eval()
    d = Discriminator(w=TINY.intention.discriminator_features).eval()
    t = torch_trajectory(dataclasses.replace(TINY.trajectory, anchor="none"), seed=12)
    paths = {name: tmp_path / f"{name}.pth" for name in ("g", "d", "model")}
    torch.save(g.state_dict(), paths["g"])
    torch.save(d.state_dict(), paths["d"])
    state = t.state_dict()
    if wrap:
        state = {"epoch": 3, "state_dict": {f"module.{k}": v for k, v in state.items()}}
    torch.save(state, paths["model"])
    return paths, (g, d, t)


def test_import_command_writes_a_checkpoint_that_loads_and_plans_like_the_original(
        tmp_path, capsys):
    paths, (g, d, t) = tiny_files(tmp_path)
    workdir = tmp_path / "imported"
    code = cli.main(["import-torch", "--generator", str(paths["g"]), "--discriminator",
                     str(paths["d"]), "--trajectory", str(paths["model"]), "--workdir",
                     str(workdir), "--config", "tiny"])
    out = capsys.readouterr().out
    assert code == 0
    assert "dropped 15 entries" in out
    summary = json.loads(out[out.index("{"):])
    assert summary["model"] == "cict" and summary["initialised"] == []

    config, params, step = cict_jax.load(workdir)
    assert step == 0 and config.trajectory.anchor == "none"
    assert json.loads((workdir / "config.json").read_text()) == config_lib.to_dict(config)
    # G from the checkpoint equals PyTorch's G.
    rng = np.random.default_rng(4)
    camera, route = (rng.uniform(-1, 1, (1, 128, 256, 3)).astype(np.float32) for _ in range(2))
    with torch.no_grad():
        x = torch.from_numpy(np.concatenate([camera, route], -1).transpose(0, 3, 1, 2).copy())
        expected = g(x).numpy().transpose(0, 2, 3, 1)
    ours = generator_model(config.intention).apply({"params": params.generator}, camera, route)
    assert max_relative_error(ours, expected) < 1e-4
    # The trajectory model from the checkpoint equals PyTorch's ModelGRU.
    model_config = config.trajectory
    maps, v0, times = trajectory_inputs(model_config, batch=1)
    condition = traj.encode(params.trajectory, jnp.asarray(maps), jnp.asarray(v0), model_config)
    kin = traj.kinematics(params.trajectory, condition[0], jnp.asarray(times[0]), model_config,
                          order=1)
    position, velocity, _ = torch_kinematics(t, torch.from_numpy(maps), torch.from_numpy(v0),
                                             torch.from_numpy(times))
    assert max_relative_error(kin.position, position[0]) < 1e-4
    assert max_relative_error(kin.velocity, velocity[0]) < 1e-4

    # Export gives back the original's files: strict load_state_dict, the same tensors.
    exported = export_torch(workdir, tmp_path / "exported")
    assert sorted(p.name for p in exported.values()) == ["d_0.pth", "g_0.pth", "model_0.pth"]
    for name, module in (("g", g), ("d", d), ("model", t)):
        loaded = torch.load(exported[name], weights_only=True)
        target = module.state_dict()
        assert set(loaded) == set(target)
        for key, value in target.items():
            if ".bn" in key:
                continue  # unused by the original: written at PyTorch's initial values
            np.testing.assert_allclose(loaded[key].numpy(), value.numpy(), rtol=1e-6, atol=1e-7,
                                       err_msg=key)
    loaded_model = ModelGRU(TINY.trajectory.gru_hidden, TINY.trajectory.gru_layers,
                            TINY.trajectory.conv_features,
                            (*TINY.trajectory.head_hidden, TINY.trajectory.basis_width))
    loaded_model.load_state_dict(torch.load(exported["model"], weights_only=True), strict=True)


def test_a_trajectory_model_alone_gives_a_trajectory_checkpoint(tmp_path, capsys):
    paths, (_, _, t) = tiny_files(tmp_path, wrap=False)
    workdir = tmp_path / "trajectory_only"
    assert cli.main(["import-torch", "--trajectory", str(paths["model"]), "--workdir",
                     str(workdir), "--config", "tiny", "--set", "model.max_speed=1"]) == 0
    config, params, step = cict_jax.load(workdir)
    assert isinstance(config, config_lib.TrajectoryTrainConfig) and step == 0
    maps, v0, times = trajectory_inputs(config.model, batch=1)
    condition = traj.encode(params, jnp.asarray(maps), jnp.asarray(v0), config.model)
    with torch.no_grad():
        r = t.condition(torch.from_numpy(maps)).numpy()
    # max_speed 1: the condition vector is the original's [r, v0] itself.
    assert max_relative_error(condition, np.concatenate([r, v0[:, None]], 1)) < 1e-4
    exported = export_torch(workdir, tmp_path / "exported")
    assert list(exported) == ["model"]


def test_wrong_shape_and_missing_tensors_are_listed_and_nothing_is_written(tmp_path, capsys):
    paths, _ = tiny_files(tmp_path, wrap=False)
    state = torch.load(paths["g"], weights_only=True)
    state["down2.model.0.weight"] = torch.zeros(16, 9, 4, 4)
    del state["final.2.bias"]
    broken = tmp_path / "broken.pth"
    torch.save(state, broken)
    workdir = tmp_path / "never"
    code = cli.main(["import-torch", "--generator", str(broken), "--trajectory",
                     str(paths["model"]), "--workdir", str(workdir), "--config", "tiny"])
    err = capsys.readouterr().err
    assert code == 2
    assert "wrong shape: down2.model.0.weight, expected (16, 8, 4, 4), found (16, 9, 4, 4)" in err
    assert "missing: final.2.bias, expected (1,)" in err
    assert not workdir.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]
    # A trajectory model given as the generator: the hint names what the file is.
    code = cli.main(["import-torch", "--generator", str(paths["model"]), "--workdir",
                     str(workdir), "--config", "tiny"])
    assert code == 2
    assert "the original's trajectory model (model_*.pth)" in capsys.readouterr().err
    assert not workdir.exists()
