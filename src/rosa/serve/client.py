"""``PolicyClient``: a remote policy server behind the same ``predict(image, instruction)`` as a local Policy."""

from __future__ import annotations

import os

import httpx
import numpy as np

from rosa.core import Bounds
from rosa.serve.schema import (
    ACT_PATH,
    HEALTH_PATH,
    IMAGE_FIELD,
    INSTRUCTION_FIELD,
    ActResponse,
    HealthResponse,
    encode_image,
)


class PolicyServerError(RuntimeError):
    """The server answered with an error; ``status`` is the HTTP code, the message is the server's ``detail``."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"policy server answered {status}: {detail}")
        self.status = status
        self.detail = detail


class PolicyClient:
    """Talks to ``rosa serve``. ``predict`` returns float32 ``(7,)`` for one image, ``(B, 7)`` for a list.

    ``image_format`` "PNG" is lossless (what the policy would see locally); "JPEG" is smaller on a slow link.
    ``http`` may be a ready ``httpx.Client`` (e.g. FastAPI's ``TestClient(app)``, to talk to an app without a port);
    its own base URL is then used.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        timeout: float = 30.0,
        image_format: str = "PNG",
        http: httpx.Client | None = None,
        api_key: str | None = None,
    ) -> None:
        """``api_key`` (default: the ``ROSA_API_KEY`` environment variable) is sent as a bearer token, for a
        server started with ``--api-key``."""
        key = api_key if api_key is not None else os.environ.get("ROSA_API_KEY") or None
        self._headers = {} if key is None else {"Authorization": f"Bearer {key}"}
        self.image_format = image_format.upper()
        if self.image_format not in ("PNG", "JPEG"):
            raise ValueError(f"PolicyClient.image_format: expected 'PNG' or 'JPEG', got {image_format!r}")
        self._http = http if http is not None else httpx.Client(base_url=url.rstrip("/"), timeout=timeout)
        self.url = str(self._http.base_url).rstrip("/")
        self._health: HealthResponse | None = None

    # -------------------------------------------------------------- Policy interface
    def predict(self, image, instruction):
        if isinstance(image, np.ndarray) and image.ndim == 3:
            if not isinstance(instruction, str):
                raise ValueError("PolicyClient.predict: one image needs one instruction string")
            return np.asarray(self.act(image, instruction).action, dtype=np.float32)
        images = list(image)
        instructions = [instruction] * len(images) if isinstance(instruction, str) else list(instruction)
        if len(images) != len(instructions):
            raise ValueError(
                f"PolicyClient.predict: {len(images)} images but {len(instructions)} instructions; expected equal"
            )
        return np.stack([self.predict(im, ins) for im, ins in zip(images, instructions, strict=True)])

    # -------------------------------------------------------------- full responses
    def act(self, image: np.ndarray, instruction: str) -> ActResponse:
        """One ``POST /act`` (multipart upload); returns the full response (action, names, tokens, latency)."""
        data = encode_image(np.asarray(image), self.image_format)
        mime = "image/png" if self.image_format == "PNG" else "image/jpeg"
        r = self._request(
            "POST",
            ACT_PATH,
            files={IMAGE_FIELD: ("image", data, mime)},
            data={INSTRUCTION_FIELD: instruction},
        )
        return ActResponse.model_validate(r.json())

    def health(self) -> HealthResponse:
        r = self._request("GET", HEALTH_PATH)
        self._health = HealthResponse.model_validate(r.json())
        return self._health

    @property
    def bounds(self) -> Bounds | None:
        """The server policy's Bounds (fetched once from ``/health``)."""
        h = self._health or self.health()
        return None if h.bounds is None else Bounds.from_dict(h.bounds.model_dump())

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        try:
            r = self._http.request(method, path, headers=self._headers, **kwargs)
        except httpx.TransportError as e:
            raise ConnectionError(
                f"policy server at {self.url} is unreachable ({type(e).__name__}: {e})"
            ) from e
        if r.status_code >= 400:
            try:
                detail = str(r.json().get("detail", r.text))
            except ValueError:
                detail = r.text
            raise PolicyServerError(r.status_code, detail)
        return r

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PolicyClient({self.url!r})"
