"""``check-visibility``: can a small model read the planner's facts from the pixels?

    python -m socialnav_moe check-visibility --out results/tiny/checks/visibility.json
        [--scenes 4000] [--heldout 1000] [--size PX] [--epochs 15] [--tower DIR]

A small probe is trained on corpus scenes and asked, on held-out scenes, for every fact the
planner reads. It measures the renderer; it changes nothing in it.

Scenes. The train scenes are the first ``--scenes`` scenes of the profile's pretraining corpus
(``synth.draw_scene(seed, PRETRAIN, i, taken)``, stream 1), the held-out scenes the first
``--heldout`` scenes of the validation stream (stream 2: the profile's validation scenes, then
further ones drawn the same way; never a test scene, which are the report's). ``taken``
holds the held-out scenes, so no train scene equals a held-out one. Each is rendered with
``draw.render(scene, size)``, ``size`` the profile's ``data.image_size`` (64 for tiny) unless ``--size`` is given.

Facts (:mod:`.visibility_facts`). :data:`FACTS` maps a name to its classes and a label function of the scene state; each
function's docstring names the planner (or dialogue) code it mirrors. Per-person facts use a
fixed slot scheme: ``p1`` is the nearest person (``Pedestrian.distance``, the quantity of the
planner's ``near``), ``p2`` the second nearest; a slot without a person is class ``none``.

Probe. One small CNN on the raw RGB pixels with one linear head per fact (summed
cross-entropies): three 3x3 conv layers (16, 32, 64 channels, batch norm, ReLU, 2x2 max pool),
the spatial map flattened (so position is kept: side, lane, distance) into a 256-unit layer,
Adam, a fixed number of epochs, one CPU thread, seeded (numpy and torch): the same arguments give
the same numbers.

``--tower DIR`` asks the same of a trained model: the probe is then an MLP (256 units, a head
per fact) on the token features the VLM's projector reads from that tower (:mod:`.tower`:
a ``pretrain-vision`` tower folder, or a VLM folder such as ``.../align/model``, whose tower Step I
may have trained). A fact the tower's features carry but the model's own description gets wrong
(``check-description``) is lost between the projector and the words, not in the tower.

Output (``--out``): per fact the held-out accuracy, the majority baseline (the train set's most
frequent class, scored on held-out), balanced accuracy, per-class recall and held-out counts,
the train accuracy, and ``beats_majority`` (the probe's error is at most half the majority
baseline's error, so a fact that is 95 % one class is not called read by its 0.95). Slot facts also carry the accuracy by the slot
person's depth (y), where the renderer's pixel sizes shrink as 1/y.
"""

from __future__ import annotations

import time

import numpy as np

from socialnav_moe.checks.visibility_facts import FACTS, labels, slot
from socialnav_moe.data import draw, synth
from socialnav_moe.data.scene_model import Scene
from socialnav_moe.errors import InputError
from socialnav_moe.io import write_json
from socialnav_moe.settings import CheckSettings

DEPTH_BINS = ((0.0, 3.0), (3.0, 5.0), (5.0, 99.0))   # slot person's y (m), for the breakdown


# ----------------------------------------------------------------------------- data
def make_split(seed: int, n_train: int, n_heldout: int, size: int):
    """Scenes, images (N, 3, H, W) uint8 and label indices (N, F) of train and held-out."""
    held = [synth.draw_scene(seed, synth.VAL, i, set())[0] for i in range(n_heldout)]
    taken = {synth.scene_key(s) for s in held}
    train = [synth.draw_scene(seed, synth.PRETRAIN, i, taken)[0] for i in range(n_train)]
    return [_encode(scenes, size) for scenes in (train, held)]


def _encode(scenes: list[Scene], size: int):
    x = np.stack([draw.render(s, size) for s in scenes]).transpose(0, 3, 1, 2).copy() \
        if scenes else np.zeros((0, 3, size, size), np.uint8)
    y = np.array([[FACTS[f][0].index(v) for f, v in labels(s).items()] for s in scenes],
                 dtype=np.int64).reshape(len(scenes), len(FACTS))
    return scenes, x, y


# ----------------------------------------------------------------------------- probe
PROBE = ("CNN on raw RGB: 3x [conv3x3 (16, 32, 64 ch) + batchnorm + ReLU + maxpool2], "
         "flatten (size/8)^2 x 64, linear 256 + ReLU, one linear head per fact; summed "
         "cross-entropy, Adam lr {lr}, batch {batch}, {epochs} epochs, 1 thread, seed {seed}")
PROBE_TOWER = ("MLP on the token features the VLM's projector reads: {tower} ({vision}, "
               "hidden_states[{layer}], {n} values, standardised on the train scenes), linear 256 "
               "+ ReLU, one linear head per fact; summed cross-entropy, Adam lr {{lr}}, batch "
               "{{batch}}, {{epochs}} epochs, 1 thread, seed {{seed}}")


def _heads(trunk, n_classes: list[int]):
    """A probe: ``trunk`` into 256 units, then one linear head per fact."""
    import torch.nn as nn

    class Probe(nn.Module):
        def __init__(self):
            super().__init__()
            self.trunk = trunk
            self.heads = nn.ModuleList(nn.Linear(256, k) for k in n_classes)

        def forward(self, x):
            h = self.trunk(x)
            return [head(h) for head in self.heads]

    return Probe()


def _net(size: int, n_classes: list[int]):
    """The pixel probe: three conv blocks, the spatial map flattened into 256 units."""
    import torch.nn as nn

    layers, c = [], 3
    for out in (16, 32, 64):
        layers += [nn.Conv2d(c, out, 3, padding=1), nn.BatchNorm2d(out), nn.ReLU(), nn.MaxPool2d(2)]
        c = out
    return _heads(nn.Sequential(*layers, nn.Flatten(), nn.Linear(64 * (size // 8) ** 2, 256),
                                nn.ReLU()), n_classes)


def _mlp(n_in: int, n_classes: list[int]):
    """The probe of ``--tower``: the flattened token features into 256 units."""
    import torch.nn as nn

    return _heads(nn.Sequential(nn.Linear(n_in, 256), nn.ReLU()), n_classes)


def pixel_inputs(x: np.ndarray):
    """uint8 ``N x 3 x H x W`` -> float pixels in [-0.5, 0.5] (the CNN probe's input)."""
    import torch

    return torch.from_numpy(x).float().div_(255.0).sub_(0.5)


def train_probe(net, xt, y: np.ndarray, epochs: int, batch: int, lr: float, seed: int):
    """Fit ``net`` (a head per fact) on inputs ``xt`` and labels ``y`` (N x F): summed
    cross-entropies, Adam with a one-cycle schedule, seeded batches."""
    import torch

    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=lr, total_steps=max(1, epochs * -(-len(xt) // batch)))
    gen = torch.Generator().manual_seed(seed)
    yt = torch.from_numpy(y)
    loss_fn = torch.nn.CrossEntropyLoss()
    for _ in range(epochs):
        net.train()
        for idx in torch.randperm(len(xt), generator=gen).split(batch):
            if len(idx) < 2:          # batch norm needs two samples
                continue
            out = net(xt[idx])
            loss = sum(loss_fn(o, yt[idx, j]) for j, o in enumerate(out))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    return net


def predict(net, xt, batch: int = 256) -> np.ndarray:
    import torch

    net.eval()
    preds = []
    with torch.no_grad():
        for i in range(0, len(xt), batch):
            out = net(xt[i:i + batch])
            preds.append(torch.stack([o.argmax(1) for o in out], 1).numpy())
    return np.concatenate(preds) if preds else np.zeros((0, len(FACTS)), np.int64)


def probe_inputs(x_tr: np.ndarray, x_he: np.ndarray, size: int, tower_dir: str | None, seed: int):
    """(net, train inputs, held-out inputs, description) for the pixels or a tower's tokens."""
    import torch

    n_classes = [len(FACTS[f][0]) for f in FACTS]
    if tower_dir is None:
        torch.manual_seed(seed)
        return _net(size, n_classes), pixel_inputs(x_tr), pixel_inputs(x_he), PROBE
    from socialnav_moe.checks.tower import load, standardise
    from socialnav_moe.train.vision.tower import tower_features

    tower, vision, layer = load(tower_dir)
    f_tr, f_he = standardise(*(tower_features(tower, x.transpose(0, 2, 3, 1), vision,
                                              kind="tokens", layer=layer)
                               for x in (x_tr, x_he)))
    torch.manual_seed(seed)
    desc = PROBE_TOWER.format(tower=tower_dir, vision=vision, layer=layer, n=f_tr.shape[1])
    return _mlp(f_tr.shape[1], n_classes), f_tr, f_he, desc


# ----------------------------------------------------------------------------- scoring
def score(y_train: np.ndarray, y_held: np.ndarray, p_held: np.ndarray, p_train: np.ndarray,
          held: list[Scene]) -> dict:
    facts = {}
    for j, name in enumerate(FACTS):
        classes = FACTS[name][0]
        yt, yh, ph = y_train[:, j], y_held[:, j], p_held[:, j]
        major = int(np.bincount(yt, minlength=len(classes)).argmax()) if len(yt) else 0
        acc = float((ph == yh).mean()) if len(yh) else float("nan")
        maj = float((yh == major).mean()) if len(yh) else float("nan")
        recall = {classes[c]: round(float((ph[yh == c] == c).mean()), 4)
                  for c in range(len(classes)) if (yh == c).any()}
        entry = {
            "accuracy": round(acc, 4), "majority": round(maj, 4),
            "majority_class": classes[major],
            "balanced_accuracy": round(float(np.mean(list(recall.values()))), 4) if recall else None,
            "train_accuracy": round(float((p_train[:, j] == yt).mean()), 4) if len(yt) else None,
            "classes": list(classes),
            "heldout_counts": {classes[c]: int((yh == c).sum()) for c in range(len(classes))},
            "recall": recall,
            "beats_majority": bool((1 - acc) <= 0.5 * (1 - maj)) if maj < 1 else False,
        }
        if name[:2] in ("p1", "p2"):
            k = int(name[1]) - 1
            ys = np.array([(slot(s, k).y if slot(s, k) else np.nan) for s in held])
            by = {}
            for lo, hi in DEPTH_BINS:
                m = (ys >= lo) & (ys < hi)
                if m.any():
                    by[f"y{lo:g}-{hi:g}" if hi < 99 else f"y{lo:g}+"] = {
                        "accuracy": round(float((ph[m] == yh[m]).mean()), 4), "n": int(m.sum())}
            entry["accuracy_by_depth"] = by
        facts[name] = entry
    return facts


def renderer_sizes(size: int) -> dict:
    """Pixel sizes of the person cues at a few depths (the final image: f = size / 2 px/m)."""
    f, h, (a, b) = size / 2, draw.CAM_HEIGHT, draw.WALK_SPREAD
    out = {}
    for y in (1.5, 3.0, 5.0, 7.0):
        m = f / y
        out[f"y{y:g}"] = {"person_height_px": round((draw.SHOULDER + 2 * draw.HEAD) * m, 2),
                          "torso_width_px": round(2 * draw.TORSO * m, 2),
                          "facing_stripe_px": round(draw.STRIPE * m, 2),
                          "head_diameter_px": round(2 * draw.HEAD * m, 2),
                          "leg_width_px": round(draw.LEG * m, 2),
                          "feet_gap_standing_px": round(2 * draw.STAND_SPREAD * m, 2),
                          "feet_gap_walking_px": [round(2 * (a + b * v) * m, 2)
                                                  for v in (0.5, 1.4)],
                          "lane_0.6m_offset_px": round(0.6 * m, 2),
                          "one_metre_depth_step_px": round(f * h / y - f * h / (y + 1), 2)}
    return out


# ----------------------------------------------------------------------------- main
def main(args, ctx) -> int:
    import torch

    data = ctx.settings.data
    if not ctx.settings.synthetic:
        raise InputError(ctx.config_file, f"profile {ctx.profile!r} has no synthetic data set "
                         "(the probe's labels are the scene state)", record=f"profiles.{ctx.profile}.data")
    checks = ctx.settings.checks or CheckSettings()
    scenes = args.scenes or checks.visibility_scenes
    heldout = args.heldout or checks.visibility_heldout
    epochs = args.epochs or checks.visibility_epochs
    size = args.size or data.image_size
    if size % 8:
        raise InputError("--size", f"must be a multiple of 8, got {size}")
    torch.set_num_threads(1)
    np.random.seed(args.seed)
    t0 = time.perf_counter()
    (_, x_tr, y_tr), (held, x_he, y_he) = make_split(data.seed, scenes, heldout, size)
    net, in_tr, in_he, probe = probe_inputs(x_tr, x_he, size, args.tower, args.seed)
    t_data = time.perf_counter() - t0
    print(f"check-visibility: {scenes} train / {heldout} held-out scenes at {size} px, {epochs} epochs",
          flush=True)
    net = train_probe(net, in_tr, y_tr, epochs, args.batch_size, args.lr, args.seed)
    t_train = time.perf_counter() - t0 - t_data
    facts = score(y_tr, y_he, predict(net, in_he), predict(net, in_tr), held)
    seconds = time.perf_counter() - t0
    result = {
        "profile": ctx.profile, "image_size": size, "data_seed": data.seed,
        "scenes": {"train": scenes, "heldout": heldout,
                   "train_source": "pretraining corpus, synth stream 1, indices 0..N-1",
                   "heldout_source": "validation stream 2, indices 0..N-1 (the validation scenes, "
                                     "then further ones drawn the same way)"},
        "probe": probe.format(lr=args.lr, batch=args.batch_size, epochs=epochs, seed=args.seed),
        "tower": args.tower,
        "facts": facts,
        "renderer_px": renderer_sizes(size),
        "threads": torch.get_num_threads(),
    }
    write_json(args.out, result)
    print(f"{'fact':22s} {'acc':>6s} {'major':>6s} {'bal':>6s} {'train':>6s}  beats majority")
    for name, f in facts.items():
        bal = f["balanced_accuracy"]
        print(f"{name:22s} {f['accuracy']:6.3f} {f['majority']:6.3f} "
              f"{bal if bal is not None else float('nan'):6.3f} {f['train_accuracy'] or 0:6.3f}"
              f"  {'yes' if f['beats_majority'] else 'no'}")
    print(f"-> {args.out} ({seconds:.0f} s: data {t_data:.0f}, training {t_train:.0f}; not in the JSON)")
    return 0
