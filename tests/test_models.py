"""Every registered model: shapes, gradients, invariances, 9-mode decoding, overfitting, extremes."""

from dataclasses import replace

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.models import MODELS, create_model
from trajpool.models.config import ModelConfig
from trajpool.models.losses import maneuver_loss, mse_loss, nll_loss, nll_xy
from trajpool.models.normalization import feature_stats
from trajpool.models.zoo import PHYSICS_BASELINES
from trajpool.removed import LAST_COMMIT

KINEMATIC = PHYSICS_BASELINES  # the physics baselines: nothing to train, no maneuver heads
TRAINABLE = [n for n in MODELS.names() if n not in KINEMATIC]
MAX_POOLS = ["sgan", "polar", "polar_vr"]


pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: one intra-op thread for tiny tensors


def _setup(name: str, b: int = 8, seed: int = 0, **kw):
    torch.manual_seed(seed)
    model = create_model(name, **kw)
    batch = random_batch(b, model.representation, model.neighbourhood, max_neighbours=8, seed=seed)
    if model.trainable:
        model.set_normalization(*feature_stats(batch))
    return model, batch


def test_registry_lists_the_paper_models_and_attributes():
    paper = {"slstm", "csp", "sgan", "polar", "polar_vr", "vlstm", "cv", "cv_raw"}
    assert set(MODELS.names()) >= paper | set(PHYSICS_BASELINES)  # a new model: one more entry, every test below
    for name in MODELS.names():
        m = create_model(name)
        assert m.name == name and isinstance(m.config, ModelConfig)
        assert m.config.neighbourhood == m.neighbourhood and m.config.maneuvers == m.maneuvers  # resolved
        assert m.representation in ("cartesian", "polar", "polar_vr")
        assert m.output_dim == (3 if m.representation == "polar_vr" else 2)
        assert m.neighbourhood in ("grid", "distance")
        if name in paper:
            assert m.neighbourhood == ("grid" if name in ("slstm", "csp") else "distance")
            assert m.trainable == (name not in KINEMATIC)
    assert create_model("csp", neighbourhood="distance").neighbourhood == "distance"


def test_create_model_ignores_none_and_rejects_unknown_arguments():
    assert create_model("polar_vr", maneuvers=None).maneuvers is True
    assert create_model("csp", maneuvers=None, dec_dim=None).config.dec_dim == 128
    with pytest.raises(ValueError, match="unknown config key.*model_args.bogus"):
        create_model("csp", bogus=1)
    with pytest.raises(KeyError, match="valid names"):
        create_model("nope")


def test_model_config_fills_the_pooling_defaults_and_refuses_another_poolings_options():
    assert create_model("csp").config.conv_dim == 64 and create_model("csp").config.mlp_dim is None
    assert create_model("polar_vr").config.mlp_dim == 256 and create_model("slstm").config.cell_fc is True
    assert create_model("sgan", mlp_dim=32).pooling.out_dim == 32
    with pytest.raises(ValueError, match="has no conv_dim"):
        create_model("sgan", conv_dim=32)
    with pytest.raises(ValueError, match="kinematic baseline.*model_args.enc_dim"):
        create_model("cv", enc_dim=32)
    with pytest.raises(ValueError, match=r"model_args.anchor: 'kalman' is not one of \['none', 'speed'\]"):
        create_model("csp", anchor="kalman")
    with pytest.raises(ValueError, match="positive integer"):
        ModelConfig(enc_dim=0)
    assert create_model("csp", enc_dim="32").config.enc_dim == 32  # strings (the command line) are coerced


@pytest.mark.parametrize("given", [{"anchor": "cv"}, {"ego_input": "moving"}, {"maneuver_hidden": 32},
                                   {"angle_encoding": "sincos"}, {"output_scale": [1.0, 5.0]}])
def test_removed_model_options_are_refused_with_the_last_commit_and_neutral_values_dropped(given):
    key, value = next(iter(given.items()))
    with pytest.raises(ValueError, match=rf"model_args.{key}=.*removed.*docs/ablations.md.*{LAST_COMMIT}"):
        create_model("polar", **given)
    neutral = {"anchor": "none", "ego_input": "native", "maneuver_hidden": 0, "angle_encoding": "raw",
               "output_scale": None}[key]
    assert create_model("polar", ModelConfig.from_dict({key: neutral}) if key == "anchor" else {key: neutral}).config \
        == create_model("polar").config


@pytest.mark.parametrize("name", MODELS.names())
def test_config_rebuilds_the_same_architecture(name):
    m = create_model(name, maneuvers=True) if name not in KINEMATIC else create_model(name)
    again = create_model(name, m.config)
    assert again.config == m.config
    assert {k: v.shape for k, v in m.state_dict().items()} == {k: v.shape for k, v in again.state_dict().items()}


@pytest.mark.parametrize("name", TRAINABLE)
@pytest.mark.parametrize("maneuvers", [False, True])
def test_shapes_weights_and_every_parameter_gets_a_gradient(name, maneuvers):
    model, batch = _setup(name, maneuvers=maneuvers)
    d = model.output_dim
    pred = model(batch, modes="true")
    assert pred.mean.shape == (8, 1, 25, d) and pred.scale_tril.shape == (8, 1, 25, d, d)
    loss = nll_loss(pred, batch) + mse_loss(pred, batch) + maneuver_loss(pred, batch)
    loss.backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, f"{name}: {pname} got no gradient"
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, f"{name}: {pname} gradient is zero/NaN"
    with torch.no_grad():
        allp = model(batch, modes="all")
    m = 9 if maneuvers else 1
    assert allp.mean.shape == (8, m, 25, d) and allp.log_weights.shape == (8, m)
    assert torch.allclose(allp.log_weights.logsumexp(1), torch.zeros(8), atol=1e-5)
    assert (allp.lat_logits is not None) == maneuvers
    assert torch.isfinite(nll_xy(allp, batch)[batch.fut_mask]).all()


@pytest.mark.parametrize("name", [n for n in TRAINABLE])
def test_nine_mode_batched_decoding_equals_each_mode_alone(name):
    model, batch = _setup(name, maneuvers=True)
    model.eval()
    with torch.no_grad():
        allp = model(batch, modes="all")
        for mode in range(9):
            lat = torch.full_like(batch.lat, mode // 3)
            lon = torch.full_like(batch.lon, mode % 3)
            one = model(replace(batch, lat=lat, lon=lon), modes="true")
            assert torch.allclose(allp.mean[:, mode], one.mean[:, 0], atol=1e-5)
            assert torch.allclose(allp.scale_tril[:, mode], one.scale_tril[:, 0], atol=1e-5)
        lp_lat = torch.log_softmax(allp.lat_logits, 1)
        lp_lon = torch.log_softmax(allp.lon_logits, 1)
        assert torch.allclose(allp.log_weights[:, 5], lp_lat[:, 1] + lp_lon[:, 2])  # mode = lat*3 + lon


def _grads(out, weight, inputs):
    return torch.autograd.grad((out * weight).sum(), inputs)


@pytest.mark.parametrize("steps", [1, 2, 9])
def test_hand_written_lstm_equals_nn_lstm_values_and_gradients(steps):
    """models/lstm.py against nn.LSTM (float64): the last hidden state of a sequence, and every
    hidden state of a constant input, with the gradients of the input and all four parameters."""
    from trajpool.models.lstm import lstm_constant_input, lstm_last_hidden

    torch.manual_seed(0)
    lstm = torch.nn.LSTM(5, 7, batch_first=True).double()
    params = list(lstm.parameters())
    x = torch.randn(4, steps, 5, dtype=torch.float64, requires_grad=True)
    ref = lstm(x)[1][0][-1]  # (N, H)
    w = torch.randn_like(ref)
    mine = lstm_last_hidden(lstm, x.permute(1, 2, 0))
    assert mine.shape == ref.shape and torch.allclose(mine, ref, atol=1e-12)
    for a, b in zip(_grads(mine, w, [x, *params]), _grads(ref, w, [x, *params])):
        assert torch.allclose(a, b, atol=1e-12)

    xc = torch.randn(3, 5, dtype=torch.float64, requires_grad=True)
    ref = lstm(xc.unsqueeze(1).expand(-1, steps, -1))[0]  # (N, steps, H)
    w = torch.randn_like(ref)
    mine = lstm_constant_input(lstm, xc, steps)
    assert mine.shape == ref.shape and torch.allclose(mine, ref, atol=1e-12)
    for a, b in zip(_grads(mine, w, [xc, *params]), _grads(ref, w, [xc, *params])):
        assert torch.allclose(a, b, atol=1e-12)


def test_inference_decoder_equals_nn_lstm_and_head():
    from trajpool.models.lstm import lstm_constant_input_inference

    torch.manual_seed(1)
    lstm, head = torch.nn.LSTM(6, 16, batch_first=True), torch.nn.Linear(16, 5)
    x = torch.randn(11, 6)
    with torch.no_grad():
        ref = head(lstm(x.unsqueeze(1).expand(-1, 25, -1))[0])
        mine = lstm_constant_input_inference(lstm, head, x, 25)
    assert mine.shape == (11, 25, 5) and torch.allclose(mine, ref, atol=1e-5)


def test_hand_written_lstm_passes_gradcheck():
    from trajpool.models.lstm import _Recurrence

    gx = torch.randn(3, 8, 4, dtype=torch.float64, requires_grad=True)  # (T, 4H, N), H = 2
    w = torch.randn(8, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: _Recurrence.apply(a, b, 3), (gx, w))
    assert torch.autograd.gradcheck(lambda a, b: _Recurrence.apply(a, b, 4), (gx[0].detach().requires_grad_(), w))


def test_csp_products_equal_the_convolutions_values_and_gradients():
    """CSP's row-window products against F.conv2d on the (B, H, 13, 3) social tensor (Deo's soc_enc),
    float64: the pooled vector and the gradients of the neighbour states and of all four parameters."""
    import torch.nn.functional as F

    from trajpool.models.pooling import POOLINGS, PoolingInput
    from trajpool.models.pooling.grid import social_tensor

    def conv2d_reference(pool, inp):  # Deo's soc_enc on the (B, H, 13 rows, 3 lanes) social tensor
        x = social_tensor(inp.nbr_h, inp.nbr_mask, inp.nbr_cell).permute(0, 3, 2, 1)
        x = F.leaky_relu(pool.conv2(F.leaky_relu(pool.conv1(x), 0.1)), 0.1)  # (B, 16, 9, 1)
        return F.max_pool2d(x, (2, 1), padding=(1, 0)).flatten(1)  # (B, 16, 5, 1) → (B, 80)

    torch.manual_seed(3)
    pool = POOLINGS.get("csp")(16, 2).double()
    b, k = 9, 10
    h = torch.randn(b, k, 16, dtype=torch.float64, requires_grad=True)
    mask = torch.rand(b, k) < 0.8
    cell = torch.randint(-1, 39, (b, k))
    cell[0, :4] = torch.tensor([0, 12, 26, 38])  # the four corners of the grid
    inp = PoolingInput(h, mask | (torch.arange(k) < 4), cell, torch.zeros(b, k, 2, dtype=torch.float64))
    mine, ref = pool(inp), conv2d_reference(pool, inp)
    assert mine.shape == ref.shape == (b, 80) and torch.allclose(mine, ref, atol=1e-12)
    w = torch.randn_like(ref)
    params = [h, pool.conv1.weight, pool.conv1.bias, pool.conv2.weight, pool.conv2.bias]
    for a, r in zip(_grads(mine, w, params), _grads(ref, w, params)):
        assert torch.allclose(a, r, atol=1e-12)


def test_social_tensor_rows_first_is_the_transposed_grid():
    from trajpool.models.pooling.grid import social_tensor

    torch.manual_seed(4)
    values = torch.randn(5, 7, 3)
    mask = torch.rand(5, 7) < 0.7
    cell = torch.randint(-2, 42, (5, 7))  # some outside the grid
    cols_first = social_tensor(values, mask, cell)  # (B, 3, 13, C)
    rows_first = social_tensor(values, mask, cell, rows_first=True)  # (B, 13, 3, C)
    assert rows_first.shape == (5, 13, 3, 3) and torch.equal(rows_first, cols_first.transpose(1, 2))


@pytest.fixture(scope="module")
def fused():
    """The compiled kernel (models/lstm_fused.cpp); built here once per machine if need be."""
    from trajpool.models.lstm import fused_kernel

    kernel = fused_kernel()
    if kernel is None:
        pytest.skip("no fused LSTM kernel here (no compiler, or TRAJPOOL_FUSED_LSTM=0): the Python path runs")
    return kernel


@pytest.mark.parametrize("steps", [1, 2, 16, 25])
def test_fused_kernel_equals_nn_lstm_values_and_gradients_in_float32(fused, steps):
    """The float32 training path (the fused kernel) against nn.LSTM: the last hidden state of a
    sequence and every hidden state of a constant input, with the gradients of the input and all four
    parameters, at the encoder's and the decoder's sizes."""
    from trajpool.models.lstm import lstm_constant_input, lstm_last_hidden

    torch.manual_seed(0)
    for hidden, n in ((64, 300), (128, 40)):
        lstm = torch.nn.LSTM(32, hidden, batch_first=True)
        params = list(lstm.parameters())
        x = torch.randn(n, steps, 32, requires_grad=True)
        ref = lstm(x)[1][0][-1]
        w = torch.randn_like(ref)
        mine = lstm_last_hidden(lstm, x.permute(1, 2, 0))
        assert torch.allclose(mine, ref, atol=2e-6)
        for a, b in zip(_grads(mine, w, [x, *params]), _grads(ref, w, [x, *params])):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
        xc = torch.randn(n, 32, requires_grad=True)
        ref = lstm(xc.unsqueeze(1).expand(-1, steps, -1))[0]
        w = torch.randn_like(ref)
        mine = lstm_constant_input(lstm, xc, steps)
        assert torch.allclose(mine, ref, atol=2e-6)
        for a, b in zip(_grads(mine, w, [xc, *params]), _grads(ref, w, [xc, *params])):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def test_fused_kernel_equals_the_python_recurrence(fused, monkeypatch):
    """Forward outputs, saved activations and gradients of the two implementations of one recurrence."""
    from trajpool.models import lstm as L

    torch.manual_seed(2)
    for gx0 in (torch.randn(16, 256, 333), torch.randn(512, 70)):  # a sequence (H 64); a constant input (H 128)
        hid = gx0.shape[-2] // 4
        w0 = torch.randn(4 * hid, hid) * 0.2
        steps = 16 if gx0.dim() == 3 else 25
        py = L.recurrence(gx0, w0, steps, save=True)
        fu = fused.forward(gx0, w0, steps, True)
        for a, b in zip(py, fu):
            assert a.shape == b.shape and torch.allclose(a, b, atol=2e-6)
        grad_h = torch.randn(steps, hid, gx0.shape[-1])
        got = {}
        for name, use in (("fused", L._use_fused), ("python", lambda gx: None)):
            monkeypatch.setattr(L, "_use_fused", use)
            gx, w = gx0.clone().requires_grad_(), w0.clone().requires_grad_()
            L._Recurrence.apply(gx, w, steps).backward(grad_h)
            got[name] = (gx.grad, w.grad)
        for a, b in zip(got["fused"], got["python"]):
            assert torch.allclose(a, b, atol=1e-4 * float(b.abs().max()))
    # an inf or NaN pre-activation: the kernel reports it and the exact path's IEEE result is returned
    gx0 = torch.randn(4, 16, 9)
    w0 = torch.randn(16, 4)
    for bad in (float("nan"), float("inf")):
        gx = gx0.clone()
        gx[2, 5, 3] = bad
        assert fused.forward(gx, w0, 4, True) == []
        got, exact = L._Recurrence.apply(gx, w0, 4), L.recurrence(gx, w0, 4, save=True)[0]
        assert torch.allclose(got, exact, atol=0, rtol=0, equal_nan=True)
        assert torch.isnan(got).any() == (bad != bad)  # a NaN propagates as in IEEE math (σ(inf) is just 1)


def test_a_built_kernel_is_imported_without_the_builder_or_its_lock(fused, monkeypatch):
    """Once built, processes import the cached file: torch's builder (and its lock file, which a killed
    process would leave behind for the next one to wait on forever) is never involved."""
    import torch.utils.cpp_extension as cpp

    from trajpool.models import lstm as L

    name, path = L._kernel_path()
    assert path.exists() and path.suffix == ".so"

    def builder(*args, **kwargs):
        raise AssertionError("the builder ran although the kernel is cached")

    monkeypatch.setattr(cpp, "load", builder)
    L.fused_kernel.cache_clear()
    try:
        kernel = L.fused_kernel()
        assert kernel is not None and kernel.__name__ == name and hasattr(kernel, "forward")
    finally:
        L.fused_kernel.cache_clear()


def test_fused_kernel_falls_back_to_the_python_path(monkeypatch, caplog, tmp_path):
    """TRAJPOOL_FUSED_LSTM=0, or a build that fails (no compiler): None, said once, and training runs."""
    import logging

    import torch.utils.cpp_extension as cpp

    from trajpool.models import lstm as L

    L.fused_kernel.cache_clear()
    try:
        monkeypatch.setenv(L.FUSED_ENV, "0")
        assert L.fused_kernel() is None
        L.fused_kernel.cache_clear()
        monkeypatch.delenv(L.FUSED_ENV)
        monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))  # an empty cache: it would build

        def no_compiler(*args, **kwargs):
            raise RuntimeError("Error checking compiler version for c++: [Errno 2] No such file or directory")

        monkeypatch.setattr(cpp, "load", no_compiler)
        with caplog.at_level(logging.INFO, logger="trajpool.models.lstm"):
            assert L.fused_kernel() is None
        assert "not available" in caplog.text and "Python recurrence" in caplog.text
        assert not any(tmp_path.iterdir())  # the failed build left nothing behind
        lstm = torch.nn.LSTM(4, 8, batch_first=True)
        x = torch.randn(5, 3, 4, requires_grad=True)
        out = L.lstm_last_hidden(lstm, x.permute(1, 2, 0))
        assert torch.allclose(out, lstm(x)[1][0][-1], atol=1e-6)
        out.sum().backward()
        assert x.grad is not None and torch.isfinite(x.grad).all()
    finally:
        L.fused_kernel.cache_clear()  # the next caller builds or loads the real one again


@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_training_and_inference_decoders_agree(name):
    """With gradients encoder and decoder run models/lstm.py, without them the fused kernel."""
    model = create_model(name, maneuvers=True).eval()
    batch = random_batch(6, model.representation, model.neighbourhood, max_neighbours=5, seed=3)
    with_grad = model(batch, modes="all")
    with torch.no_grad():
        without = model(batch, modes="all")
    assert with_grad.mean.requires_grad and not without.mean.requires_grad
    assert torch.allclose(with_grad.mean, without.mean, atol=1e-5)
    assert torch.allclose(with_grad.scale_tril, without.scale_tril, atol=1e-5)

def _permute_neighbours(batch, perm):
    return replace(batch, nbr_hist=batch.nbr_hist[:, perm], nbr_mask=batch.nbr_mask[:, perm],
                   nbr_cell=batch.nbr_cell[:, perm], nbr_xy=batch.nbr_xy[:, perm])


@pytest.mark.parametrize("name", MAX_POOLS + ["slstm", "csp"])
def test_output_does_not_depend_on_neighbour_order(name):
    model, batch = _setup(name)
    model.eval()
    perm = torch.randperm(batch.nbr_mask.shape[1], generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        a = model(batch).mean
        b = model(_permute_neighbours(batch, perm)).mean
    assert torch.allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("name", MAX_POOLS)
def test_max_poolings_see_the_neighbours(name):
    model, batch = _setup(name)
    with torch.no_grad():
        a = model(batch).mean
        moved = batch.nbr_hist.clone()
        moved[..., 0] = moved[..., 0] + 3.0  # every neighbour 3 m further (r) / right (x)
        b = model(replace(batch, nbr_hist=moved)).mean
    assert not torch.allclose(a, b, atol=1e-4)


@pytest.mark.parametrize("name", ["slstm", "csp"])
def test_grid_poolings_react_to_a_neighbour_changing_cell(name):
    model, batch = _setup(name)
    with torch.no_grad():
        a = model(batch).mean
        i, j = torch.nonzero(batch.nbr_cell >= 0)[0].tolist()
        cell = batch.nbr_cell.clone()
        used = set(cell[i].tolist())
        cell[i, j] = next(c for c in range(39) if c not in used and c != 19)
        b = model(replace(batch, nbr_cell=cell)).mean
    assert not torch.allclose(a[i], b[i], atol=1e-5)  # that sample changes ...
    others = [k for k in range(len(batch)) if k != i]
    assert torch.allclose(a[others], b[others], atol=1e-6)  # ... and no other


@pytest.mark.parametrize("name", MODELS.names())
def test_no_neighbours_at_all_and_all_padding_give_the_same_finite_output(name):
    model, batch = _setup(name, maneuvers=True) if name not in KINEMATIC else _setup(name)
    model.eval()
    empty = replace(batch, nbr_hist=batch.nbr_hist[:, :0], nbr_mask=batch.nbr_mask[:, :0],
                    nbr_cell=batch.nbr_cell[:, :0], nbr_xy=batch.nbr_xy[:, :0])
    padded = replace(batch, nbr_mask=torch.zeros_like(batch.nbr_mask), nbr_cell=torch.full_like(batch.nbr_cell, -1))
    with torch.no_grad():
        a, b = model(empty, modes="all"), model(padded, modes="all")
    assert torch.isfinite(a.mean).all() and torch.isfinite(a.scale_tril).all()
    assert torch.allclose(a.mean, b.mean, atol=1e-6) and torch.allclose(a.log_weights, b.log_weights, atol=1e-6)


@pytest.mark.parametrize("name", TRAINABLE)
def test_extreme_inputs_give_finite_losses_and_gradients(name):
    model, batch = _setup(name, maneuvers=True)
    big = replace(batch, hist=batch.hist * 1e6, nbr_hist=batch.nbr_hist * 1e6, fut=batch.fut * 1e3,
                  fut_xy=batch.fut_xy * 1e3)
    pred = model(big, modes="all")
    loss = nll_loss(pred, big) + mse_loss(pred, big) + maneuver_loss(pred, big)
    assert torch.isfinite(loss)
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    assert torch.isfinite(nll_xy(pred, big)[big.fut_mask]).all()


@pytest.mark.parametrize("name", TRAINABLE)
def test_every_trainable_model_overfits_a_tiny_batch(name):
    model, batch = _setup(name, b=8, seed=1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    with torch.no_grad():
        first = mse_loss(model(batch), batch).item()
    for _ in range(250):
        loss = mse_loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first / 10, f"{name}: MSE {first:.3g} → {loss.item():.3g}"


def test_mismatched_batch_and_bad_arguments_raise_clearly():
    model, batch = _setup("polar")
    with pytest.raises(ValueError, match="expects polar inputs"):
        model(random_batch(2, "cartesian"))
    with pytest.raises(ValueError, match="modes"):
        model(batch, modes="some")
    with pytest.raises(ValueError, match="shape"):
        model.set_normalization(torch.zeros(3), torch.ones(3))
    with pytest.raises(ValueError, match="std > 0"):
        model.set_normalization(torch.zeros(2), torch.zeros(2))


def test_normalization_is_applied_inside_forward():
    model, batch = _setup("sgan")
    model.eval()
    with torch.no_grad():
        a = model(batch).mean
        mean, std = model.in_mean.clone(), model.in_std.clone()
        shifted = replace(batch, hist=batch.hist * 2 + 1, nbr_hist=torch.where(
            batch.nbr_mask[..., None, None], batch.nbr_hist * 2 + 1, batch.nbr_hist))
        model.set_normalization(mean * 2 + 1, std * 2)
        b = model(shifted).mean
    assert torch.allclose(a, b, atol=1e-4)


def test_feature_stats_ignore_padded_neighbours():
    batch = random_batch(16, "cartesian", seed=0)
    mean, std = feature_stats(batch)
    pts = torch.cat((batch.hist.reshape(-1, 2), batch.nbr_hist[batch.nbr_mask].reshape(-1, 2)))
    assert torch.allclose(mean, pts.mean(0), atol=1e-4) and torch.allclose(std, pts.std(0, unbiased=False), atol=1e-4)


@pytest.mark.parametrize("name", MODELS.names())
def test_models_run_on_batches_from_the_real_assembler(name):
    """The agreed interface end to end: Dataset.from_tracks → BatchAssembler → model → nll_xy."""
    scenes = pytest.importorskip("scenes")
    from trajpool.data.batch import BatchAssembler, FeatureConfig
    from trajpool.data.dataset import Dataset

    ds = Dataset.from_tracks(scenes.to_table(scenes.neighbour_scene().columns()))
    model = create_model(name, maneuvers=True) if name not in KINEMATIC else create_model(name)
    fc = FeatureConfig(representation=model.representation, neighbourhood=model.neighbourhood)
    batch = BatchAssembler(ds, fc)(torch.arange(min(ds.num_samples, 32)))
    if model.trainable:
        model.set_normalization(*feature_stats(batch))
    pred = model(batch, modes="all")
    assert pred.mean.shape[0] == len(batch)
    nll = nll_xy(pred, batch)
    assert torch.isfinite(nll[batch.fut_mask]).all() and torch.isnan(nll[~batch.fut_mask]).all()
    if model.trainable:
        (nll_loss(model(batch), batch) + maneuver_loss(pred, batch)).backward()
