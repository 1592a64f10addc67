import threading

import numpy as np

from rosa.serve.batching import BatchingPredictor


def test_batching_groups_queued_requests_by_image_size(policy, image):
    """Deterministic, whatever the machine's load: the first request holds the worker inside the policy
    until the other five are queued, so the worker's next round must batch them (by image size)."""
    entered, release = threading.Event(), threading.Event()

    class Gated:
        def __init__(self) -> None:
            self.first = True

        def predict(self, images, instructions):
            if self.first:
                self.first = False
                entered.set()
                assert release.wait(60), "test never released the worker"
            return policy.predict(images, instructions)

    predictor = BatchingPredictor(Gated(), max_batch=8, batch_wait_ms=0.0)
    other = np.zeros((32, 32, 3), np.uint8)
    try:
        first = predictor.submit(image, "pick")
        assert entered.wait(60)
        rest = [predictor.submit(im, "pick") for im in [image, image, other, image, image]]
        release.set()
        results = [f.result(timeout=60) for f in [first, *rest]]
    finally:
        predictor.close()
    for im, (action, _, _) in zip([image, image, image, other, image, image], results, strict=True):
        np.testing.assert_allclose(action, policy.predict(im, "pick"), atol=1e-6)
    served = policy.calls[:-6]  # the reference predictions above were appended after the served calls
    assert served == [
        1,
        4,
        1,
    ]  # the held request, then the four same-size images together, then the other size
