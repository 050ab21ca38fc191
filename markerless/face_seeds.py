"""Which synthetic people the face training renders: identity seeds spread over skin tones, and
take seeds whose heads are dark-skinned (the heads the detector misses most).

A take's or a rendered face's head is ``markerless.synthetic.face_texture.face_identity(seed)``;
these helpers pick seeds by that head's skin colour, so a training set can hold as many dark
faces as light ones instead of the one in five or six that seeds give when drawn in order.
"""

from __future__ import annotations

import numpy as np

from capture.errors import InputError

__all__ = [
    "TRAIN_IDENTITY_BASE",
    "TRAIN_SKIN_TONE_BINS",
    "DARK_TAKE_SEED_BASE",
    "skin_tone",
    "balanced_identities",
    "dark_take_seeds",
]

#: Identity seeds of the rendered training faces start here, far from the small seeds that
#: ``markerless synth`` takes (a take's head is ``face_identity(seed)``), the test scenes
#: (``10_000 + seed``) and identification sets, so no test head was seen in training.
TRAIN_IDENTITY_BASE = 5_000_000

#: Skin-tone bins (mean BGR of the skin colour) the training identities are drawn evenly from
#: (:func:`balanced_identities`): drawn at random, dark skin is about one face in six of the
#: rendered set, and the detector then missed most dark-skinned heads in front of light walls.
TRAIN_SKIN_TONE_BINS = (0.0, 0.4, 0.55, 0.7, 1.01)


def skin_tone(seed: int) -> float:
    """The skin tone of seed ``seed``'s head: the mean of ``face_identity(seed).skin_bgr`` (0 black, 1 white)."""
    from markerless.synthetic.face_texture import face_identity

    return float(np.mean(face_identity(int(seed)).skin_bgr))


def balanced_identities(n: int, base: int = TRAIN_IDENTITY_BASE, bins=TRAIN_SKIN_TONE_BINS) -> list[int]:
    """``n`` identity seeds from ``base`` up, as evenly spread over the skin-tone bins as possible.

    Seeds are scanned in order and each is kept while its bin (by the mean of
    :attr:`~markerless.synthetic.face_texture.FaceIdentity.skin_bgr`) is short of its share.

    Returns
    -------
    list of int, sorted
    """
    if n < 1:
        raise InputError(f"balanced_identities: n must be >= 1, got {n}")
    edges = np.asarray(bins, dtype=np.float64)
    k = len(edges) - 1
    want = [n // k + (1 if b < n % k else 0) for b in range(k)]
    got: list[list[int]] = [[] for _ in range(k)]
    seed = int(base)
    while any(len(g) < w for g, w in zip(got, want)):
        if seed - base > 200 * n + 10_000:
            raise InputError(f"balanced_identities: could not fill the skin-tone bins {tuple(bins)} from seed {base}")
        b = int(np.searchsorted(edges, skin_tone(seed), side="right") - 1)
        if 0 <= b < k and len(got[b]) < want[b]:
            got[b].append(seed)
        seed += 1
    return sorted(x for g in got for x in g)


#: Seeds of the extra dark-skinned take heads (:func:`dark_take_seeds`) are searched from here
#: up (``+ 2000 seed``), apart from the takes of
#: :data:`markerless.faces_training.TAKE_TRAIN_SEED_BASE` and far from any
#: seed a test gives.
DARK_TAKE_SEED_BASE = 7_000_000


def dark_take_seeds(n: int, base: int = DARK_TAKE_SEED_BASE, tone_below: float = TRAIN_SKIN_TONE_BINS[1]) -> list[int]:
    """The first ``n`` take seeds from ``base`` up whose head (``face_identity(seed)``, as
    ``markerless synth`` renders it) has a skin tone (mean of its ``skin_bgr``) under ``tone_below``:
    the darkest of :data:`TRAIN_SKIN_TONE_BINS`' bins, about one seed in five.

    Returns
    -------
    list of int, increasing
    """
    if n < 0:
        raise InputError(f"dark_take_seeds: n must be >= 0, got {n}")
    out, seed = [], int(base)
    while len(out) < n:
        if seed - base > 100 * n + 10_000:
            raise InputError(f"dark_take_seeds: found {len(out)} of {n} heads with a skin tone under {tone_below} from seed {base}")
        if skin_tone(seed) < tone_below:
            out.append(seed)
        seed += 1
    return out
