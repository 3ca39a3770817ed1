"""cull's analyser (as meshoptimizer pairs each optimiser with an analyser): the error of
a cull measured the way users check it — N eye points, each seen through each window at
its pixel resolution with the off-axis frustum; a pixel is missing where the full model
shows a surface the culled model does not.
"""

import numpy as np

from meshprep.core import tolerance
from meshprep.cull import kernels as rk
from meshprep.cull.caster import BATCH, view_pixels

#: pixels of a view cast at once
VIEW_BATCH = BATCH


def validate(caster, masks, windows, eyes_local, stride=1, progress=None):
    """Missing pixels per view for every mask in ``masks`` (list of (n_model,) bool).

    Each view is one eye through one window at its pixel resolution (pixel centres on a grid
    of ``stride``, counts scaled by stride²). A pixel is missing where the full model's
    first front hit is a face the mask removed (the culled faces are a subset of the full
    model's, so the culled render differs exactly there).

    Returns a dict of arrays: ``missing`` (n_masks, n_views) float64 [px], ``covered``
    (n_views,) [px of model], ``window`` (n_views,) int, ``eye`` (n_views,) int.
    """
    W = rk.window_table(windows)
    tasks = [(e, wi) for e in range(len(eyes_local)) for wi in range(len(windows))]
    stack = np.ascontiguousarray(np.stack(masks))  # (n_masks, n_model)
    eps = tolerance.EXACT * caster.extent

    def job(task):
        e, wi = task
        eye = np.asarray(eyes_local[e], np.float64)
        w = windows[wi]
        if float((w.origin - eye) @ w.normal) >= -tolerance.PLANE * caster.extent:
            return None  # eye in (or behind) the window's plane: no view
        n = view_pixels(w, stride)
        # a view is cast VIEW_BATCH pixels at a time: the memory a view takes does not grow
        # with the window's pixels (a 16384 x 16384 window is 268M rays: 8.6 GB of rows)
        m = min(n, VIEW_BATCH)
        R = np.empty((m, rk.ROW), np.float32)
        back = np.empty(m, np.int64)
        missing = np.zeros(len(stack), np.int64)
        covered = 0
        n_cast = 0
        for start in range(0, n, m):
            k = min(m, n - start)
            rk.pixel_rays(W, wi, w.pixels[0], w.pixels[1], stride, start, k, eye, eps, R.reshape(-1))
            O, D = R[:k, 0:3], R[:k, 4:7]
            n_cast += k
            prim = caster.scene.run(O, D)
            for r in range(9):
                c, nb_ = rk.view_counts(prim, D, caster.facing, caster.normals32, caster.n_model, stack, missing,
                                        back)
                covered += c
                if nb_ == 0 or r == 8:
                    break
                idx = back[:nb_].copy()
                O, D = caster._continue(O, D, prim, idx)
                prim = caster.scene.run(O, D)
                n_cast += nb_
        return missing, covered, n_cast

    missing, covered, window, eye_of = [], [], [], []
    chunk = max(1, 8 * caster.threads)
    for s in range(0, len(tasks), chunk):
        part = tasks[s:s + chunk]
        for (e, wi), r in zip(part, list(caster.map(job, part))):
            if r is None:
                continue
            caster.rays_cast += r[2]
            missing.append(r[0] * stride * stride)
            covered.append(r[1] * stride * stride)
            window.append(wi)
            eye_of.append(e)
        if progress:
            progress(len(part))
    return {"missing": np.array(missing, np.float64).T.reshape(len(masks), -1),
            "covered": np.array(covered, np.float64), "window": np.array(window, np.int64),
            "eye": np.array(eye_of, np.int64)}


def validation_eyes(box, n, seed=0):
    """(n, 3) float64: the validation's eye points, uniform in ``box``, from a random
    stream independent of every stream the sampler draws from."""
    rng = np.random.default_rng([int(seed), 0x5EED, 0xF00D])
    return np.asarray(box.min) + rng.random((n, 3)) * np.asarray(box.size)


def summarise_validation(result, k, windows, eyes_world, stride):
    """The report's validation figures for mask ``k`` of :func:`validate`'s result."""
    miss = result["missing"][k]
    if not len(miss):
        return {"views": 0}
    pixels = np.array([windows[w].pixels[0] * windows[w].pixels[1] for w in result["window"]], np.float64)
    worst = int(np.argmax(miss))
    return {
        "views": len(miss),
        "eyes": len(np.unique(result["eye"])),
        "pixel_stride": int(stride),
        "mean_missing_px": float(miss.mean()),
        "max_missing_px": float(miss.max()),
        "mean_missing_share": float((miss / pixels).mean()),
        "max_missing_share": float((miss / pixels).max()),
        "views_with_missing": int((miss > 0).sum()),
        "mean_model_px": float(result["covered"].mean()),
        "worst_view": {"eye_m": [float(x) for x in eyes_world[result["eye"][worst]]],
                       "window": windows[result["window"][worst]].name, "missing_px": float(miss[worst])},
    }
