"""A deadband that follows the predictor's own uncertainty: a head that predicts each cable's error, calibrated.

The head is linear on the model's FC-32 activations, the features F_int is read from, so it costs the firmware 3 more
rows of the output layer. Split conformal on the validation block, which training never saw:

- on its first half the head is fitted to the `FIT_QUANTILE` quantile of each cable's |error| (pinball loss): where
  the model has been wrong (stops at high tension, fast motion) it predicts a larger error, where it has been right
  (rests near home) a smaller one. Fitted on the training block instead, it learns the model's training error, which
  says little about its error elsewhere (measured: the calibration then pinned it at the ceiling);
- on the rests of its second half (power-ons included) it is calibrated. The ceiling is the fixed rest deadband
  there (the `coverage` quantile of |error|), so the adaptive deadband is never wider than the fixed one; the floor is
  that quantile over the rests the head is most confident about (its lowest decile); the multiplier m per cable is
  the smallest for which lambda(t) = clamp(m s(t), floor, ceiling) covers `coverage` of those rest ticks, and of the
  first half's rest ticks too (the ceiling rises if they need it).

So the stated coverage holds at rests on the calibration half by construction; `coverage_report` measures it on any
other recording, which is the test that matters. Written here rather than taken from a conformal-prediction library
because the calibration must respect the firmware's clamp, and it is a one-dimensional search per cable.
"""

from __future__ import annotations

import numpy as np
import torch

from host.learn.dataset import DataError, Dataset, denormalise, rest_stretches, run_ranges

FIT_QUANTILE = 0.99  # the head's target: a high quantile the fit still sees well, scaled by the calibration
CONFIDENT_FRACTION = 0.1  # the floor: the coverage quantile over the rests with the smallest predicted error
IRLS_PASSES = 30
MULTIPLIER_LIMIT = 1000.0  # a head that needs more to cover the rests is no better than the fixed ceiling


@torch.no_grad()
def features(model, x: np.ndarray, chunk: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """(FC-32 activations after the ReLU, normalised prediction) over one stretch from zero state, as the firmware."""
    state, feats, preds = None, [], []
    fc1, relu, fc2 = model.head[0], model.head[1], model.head[2]
    for a in range(0, len(x), chunk):
        out, state = model.rnn(torch.from_numpy(x[a:a + chunk])[None], state)
        z = relu(fc1(out[0]))
        feats.append(z.numpy())
        preds.append(fc2(z).numpy())
    return np.concatenate(feats), np.concatenate(preds)


def collect(model, data: Dataset, ranges, still_ticks: int, norm: dict):
    """Activations, signed errors (N) and the rest mask over `ranges`, each from zero state, in the model's
    normalisation `norm`: a range that starts where its run starts is a power-on, scored from its first tick; others
    skip WARMUP ticks."""
    x, _ = data.normalise_with(norm)
    feats, errs, rests = [], [], []
    for a, b, skip, rest in rest_stretches(data, ranges, still_ticks):
        z, y = features(model, x[a:b])
        pred = denormalise(y, norm)
        feats.append(z[skip:])
        errs.append((pred - data.tension[a:b])[skip:])
        rests.append(rest[skip:])
    if not feats:
        raise DataError("no stretch of the recording is long enough to fit the deadband head")
    return np.concatenate(feats), np.concatenate(errs), np.concatenate(rests)


def fit_head(feats: np.ndarray, magnitude: np.ndarray, quantile: float = FIT_QUANTILE):
    """Linear weights (3, F) and biases (3,) in N: each cable's `quantile` of |error| given the activations.

    Linear quantile regression by iteratively reweighted least squares: each pass solves a weighted normal equation
    of F + 1 unknowns, seconds for hundreds of thousands of ticks. In torch (float64) so that it keeps to the
    threads training was given."""
    a = torch.from_numpy(np.c_[feats.astype(float), np.ones(len(feats))])
    ridge = 1e-6 * len(a) * torch.eye(a.shape[1], dtype=torch.float64)
    weight, bias = np.zeros((magnitude.shape[1], feats.shape[1])), np.zeros(magnitude.shape[1])
    for k in range(magnitude.shape[1]):
        e = torch.from_numpy(magnitude[:, k].astype(float))
        beta = torch.linalg.solve(a.T @ a + ridge, a.T @ e)  # least squares (the mean): the start
        floor = 1e-3 * max(float(e.mean()), 1e-9)
        for _ in range(IRLS_PASSES):
            r = e - a @ beta
            w = torch.where(r > 0, quantile, 1.0 - quantile) / r.abs().clamp_min(floor)
            aw = a * w[:, None]
            beta = torch.linalg.solve(aw.T @ a + ridge, aw.T @ e)
        weight[k], bias[k] = beta[:-1].numpy(), float(beta[-1])
    return weight, bias


def calibrate(scale: np.ndarray, magnitude: np.ndarray, coverage: float, given_floor=None, given_ceiling=None) -> dict:
    """Floor, ceiling and multiplier per cable so that clamp(m s, floor, ceiling) covers `coverage` of the ticks.
    A given floor is kept; a given ceiling is raised where these ticks need more."""
    n_cables = magnitude.shape[1]
    # "higher": a value the data hold, so that the ceiling alone covers at least `coverage`
    needed = np.quantile(magnitude, coverage, axis=0, method="higher")
    ceiling = needed if given_ceiling is None else np.maximum(np.asarray(given_ceiling, float), needed)
    floor, mult = np.zeros(n_cables), np.zeros(n_cables)
    for k in range(n_cables):
        s, e = scale[:, k], magnitude[:, k]
        if given_floor is not None:
            floor[k] = min(given_floor[k], ceiling[k])
        else:
            confident = s <= np.quantile(s, CONFIDENT_FRACTION)
            floor[k] = min(np.quantile(e[confident], coverage, method="higher"), ceiling[k])

        def covered(m):
            return np.mean(e <= np.clip(m * s, floor[k], ceiling[k]))

        lo, hi = 0.0, 1.0
        while covered(hi) < coverage and hi < MULTIPLIER_LIMIT:  # the ceiling alone covers it, so this ends
            hi *= 2.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if covered(mid) >= coverage else (mid, hi)
        mult[k] = hi
    return {"floor_N": floor.tolist(), "ceiling_N": ceiling.tolist(), "multiplier": mult.tolist()}


def deadband_of(deadband: dict, feats: np.ndarray) -> np.ndarray:
    """lambda(t) per cable (N) of a calibrated head at the given activations (float; the firmware's is in mN)."""
    head = deadband["head"]
    raw = feats @ np.asarray(head["weight_N"]).T + np.asarray(head["bias_N"])
    return np.clip(raw, deadband["floor_N"], deadband["ceiling_N"])


def uncertainty_deadband(model, data: Dataset, norm: dict, still_ticks: int, coverage: float) -> dict:
    """The "uncertainty" deadband of a trained LSTM or GRU (normalisation `norm`) on its training recording, split
    conformal on the validation block, which training never saw: the head is fitted on its first half and calibrated
    on the rests of its second. The stored head's weights include the multiplier: lambda = clamp(w a + b, floor,
    ceiling)."""
    feats, err, rest = collect(model, data, data.validation, still_ticks, norm)
    half = len(feats) // 2
    weight, bias = fit_head(feats[:half], np.abs(err[:half]))
    calibration = rest.copy()
    calibration[:half] = False
    if not calibration.any():
        raise DataError("the second half of the validation block holds no rest long enough to calibrate the deadband; "
                        "record longer, or give --deadband rest")
    cal = calibrate(feats[calibration] @ weight.T + bias, np.abs(err[calibration]), coverage)
    # the fit half's rests must be covered too: the head's 33 numbers per cable barely flatter them, and the two halves
    # hold twice the rest stretches, which is what a coverage across recordings depends on (rest ticks come in long
    # correlated stretches, so one recording's tick quantile rests on a few hundred of them)
    fit_rest = rest.copy()
    fit_rest[half:] = False
    if fit_rest.any():
        also = calibrate(feats[fit_rest] @ weight.T + bias, np.abs(err[fit_rest]), coverage,
                         given_floor=cal["floor_N"], given_ceiling=cal["ceiling_N"])
        cal["multiplier"] = np.maximum(cal["multiplier"], also["multiplier"]).tolist()
        cal["ceiling_N"] = also["ceiling_N"]
    m = np.asarray(cal["multiplier"])
    # a cable whose head needs a huge multiplier to cover its rests knows nothing useful: its deadband is fixed at the
    # ceiling (zero weights, the ceiling as bias), which also keeps the firmware's int16 rows representable
    useless = m >= MULTIPLIER_LIMIT
    weight[useless], bias[useless], m[useless] = 0.0, np.asarray(cal["ceiling_N"])[useless], 1.0
    cal["multiplier"] = m.tolist()
    deadband = {"method": "uncertainty", "quantile": coverage, "fit_quantile": FIT_QUANTILE,
                "fixed_cables": np.flatnonzero(useless).tolist(),
                "head": {"weight_N": (weight * m[:, None]).tolist(), "bias_N": (bias * m).tolist()}, **cal,
                "fit_ticks": half, "rest_points": int(calibration.sum()), "lambda_N": cal["ceiling_N"]}
    lam = deadband_of(deadband, feats[half:])
    at_rest, moving = rest[half:], ~rest[half:]
    deadband["calibration"] = {
        "rest_coverage": np.mean(np.abs(err[half:][at_rest]) <= lam[at_rest], axis=0).tolist(),
        "rest_lambda_median_N": np.median(lam[at_rest], axis=0).tolist(),
        "moving_lambda_median_N": np.median(lam[moving], axis=0).tolist() if moving.any() else None}
    return deadband


def coverage_report(model, deadband: dict, data: Dataset, norm: dict, still_ticks: int) -> dict:
    """How much of another recording's rest error the deadband covers (every run from its power-on), and how wide
    it is there."""
    feats, err, rest = collect(model, data, run_ranges(data), still_ticks, norm)
    if not rest.any():
        raise DataError(f"recording '{data.identity['path']}' holds no rest to check the deadband on")
    lam = deadband_of(deadband, feats) if deadband.get("head") else np.broadcast_to(
        np.asarray(deadband["lambda_N"]), err.shape)
    magnitude = np.abs(err)
    return {"recording": data.identity.get("path"), "rest_ticks": int(rest.sum()),
            "stated": deadband.get("quantile"),
            "rest_coverage": np.mean(magnitude[rest] <= lam[rest], axis=0).tolist(),
            "rest_lambda_median_N": np.median(lam[rest], axis=0).tolist(),
            "rest_lambda_p10_N": np.quantile(lam[rest], 0.1, axis=0).tolist(),
            "moving_coverage": np.mean(magnitude[~rest] <= lam[~rest], axis=0).tolist() if (~rest).any() else None}

