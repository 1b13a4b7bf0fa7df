"""Prompt writer and anchor judge over any OpenAI-compatible chat-completions API.

Gemini's OpenAI-compatible endpoint, vLLM, Ollama and LM Studio all accept images as
PNG data URLs in ``messages[].content``. Plain httpx: timeouts, retries with backoff on
429/5xx/connection errors, one clear error for anything else.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import time
from typing import Any

import httpx
import numpy as np
import torch
from PIL import Image

from ..io.pixels import to_uint8
from .base import AnchorJudge, PriorError, PromptWriter, ScoreCard

__all__ = ["ChatClient", "VLMError", "VLMPromptWriter", "VLMJudge", "parse_json_answer"]

PROMPT_SYSTEM = (
    "You describe the physical space between two photographs of one place, for an image "
    "generator that will paint a view bridging them. Answer with one paragraph of at most 60 words: "
    "indoor or outdoor, materials, colours, lighting, and what connects the right edge of the first "
    "photo to the left edge of the second. No preamble."
)
JUDGE_SYSTEM = (
    "You judge whether a candidate image is a plausible view of the space between two photographs "
    "of one place: it must continue both, with consistent geometry, lighting and style. "
    'Answer only with JSON: {"score": <0-10>, "reason": "<one sentence>"}.'
)


class VLMError(PriorError):
    pass


def _data_url(image: torch.Tensor | np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(to_uint8(image)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def parse_json_answer(text: str) -> dict[str, Any]:
    """The first JSON object in a model's answer (code fences and chatter allowed)."""
    fenced = re.search(r"```(?:json)?\s*(\{.*?\})\s*```", text, re.S)
    candidates = [fenced.group(1)] if fenced else []
    start = text.find("{")
    while start != -1:
        depth = 0
        for i in range(start, len(text)):
            depth += {"{": 1, "}": -1}.get(text[i], 0)
            if depth == 0:
                candidates.append(text[start:i + 1])
                break
        start = text.find("{", start + 1)
    for c in candidates:
        try:
            value = json.loads(c)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    raise VLMError(f"the model's answer is not the JSON asked for: {text[:200]!r}")


class ChatClient:
    def __init__(self, base_url: str, model: str, *, api_key_env: str = "GLADOS_VLM_API_KEY",
                 timeout_s: float = 120.0, retries: int = 2, temperature: float = 0.2, max_tokens: int = 300,
                 backoff_s: float = 0.5):
        if not base_url:
            raise PriorError("the VLM backend needs vlm.base_url (e.g. http://127.0.0.1:8000/v1)")
        if not model:
            raise PriorError("the VLM backend needs vlm.model (the model name the server serves)")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.api_key_env = api_key_env
        self.timeout_s = timeout_s
        self.retries = retries
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.backoff_s = backoff_s

    def _headers(self) -> dict[str, str]:
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        return headers

    def chat(self, system: str, text: str, images: list[Any]) -> str:
        content: list[dict[str, Any]] = [{"type": "text", "text": text}]
        content += [{"type": "image_url", "image_url": {"url": _data_url(img)}} for img in images]
        body = {
            "model": self.model,
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
            "messages": [{"role": "system", "content": system}, {"role": "user", "content": content}],
        }
        last_error = ""
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(self.backoff_s * 2 ** (attempt - 1))
            try:
                resp = httpx.post(self.url, json=body, headers=self._headers(), timeout=self.timeout_s)
            except httpx.TimeoutException:
                last_error = f"no answer within {self.timeout_s:.0f} s"
                continue
            except httpx.HTTPError as exc:
                last_error = f"cannot reach {self.url} ({type(exc).__name__}: {exc})"
                continue
            if resp.status_code == 429 or resp.status_code >= 500:
                last_error = f"HTTP {resp.status_code} from {self.url}: {resp.text[:200]}"
                continue
            if resp.status_code >= 400:
                raise VLMError(f"HTTP {resp.status_code} from {self.url}: {resp.text[:300]}")
            try:
                data = resp.json()
                answer = data["choices"][0]["message"]["content"]
            except (ValueError, KeyError, IndexError, TypeError):
                raise VLMError(f"unexpected reply from {self.url}: {resp.text[:300]!r}") from None
            if isinstance(answer, list):  # some servers return content parts
                answer = "".join(p.get("text", "") for p in answer if isinstance(p, dict))
            if not isinstance(answer, str) or not answer.strip():
                raise VLMError(f"empty answer from {self.url}")
            return answer.strip()
        raise VLMError(f"the VLM request failed after {self.retries + 1} attempts: {last_error}")


class VLMPromptWriter(PromptWriter):
    def __init__(self, client: ChatClient):
        self.client = client

    def describe(self, image_a, image_b) -> str:
        answer = self.client.chat(PROMPT_SYSTEM, "Describe the space between these two photos.", [image_a, image_b])
        if answer.lstrip().startswith("{"):
            answer = str(parse_json_answer(answer).get("prompt", answer))
        return " ".join(answer.strip().strip('"').split())


class VLMJudge(AnchorJudge):
    def __init__(self, client: ChatClient):
        self.client = client

    def score(self, image_a, image_b, candidates, layouts=None) -> list[ScoreCard]:
        cards = []
        for cand in candidates:
            answer = self.client.chat(
                JUDGE_SYSTEM, "First photo, second photo, then the candidate view between them.",
                [image_a, image_b, cand],
            )
            parsed = parse_json_answer(answer)
            try:
                raw = float(parsed["score"])
            except (KeyError, TypeError, ValueError):
                raise VLMError(f"the judge's answer has no numeric score: {answer[:200]!r}") from None
            if not 0 <= raw <= 10:
                raise VLMError(f"the judge's score {raw} is outside 0-10")
            cards.append(ScoreCard(total=raw / 10, terms={"vlm": raw / 10},
                                   details={"reason": str(parsed.get("reason", ""))[:300]}))
        return cards
