"""The VLM prompt writer and judge against a real local HTTP server with scripted answers."""

import base64

import pytest
import torch

from glados.settings.files import load_config
from glados.priors import build_priors
from glados.priors.vlm import ChatClient, VLMError, VLMJudge, VLMPromptWriter, parse_json_answer

from helpers.chat_server import Reply, ScriptedChatServer


def _img(v: float = 0.5) -> torch.Tensor:
    return torch.full((24, 32, 3), v)


def _client(server, **kw) -> ChatClient:
    kw = {"retries": 2, "backoff_s": 0.01, "timeout_s": 5.0, **kw}
    return ChatClient(server.base_url, "test-model", api_key_env="GLADOS_TEST_KEY", **kw)


def test_prompt_writer_sends_both_images_and_returns_the_text(monkeypatch):
    monkeypatch.setenv("GLADOS_TEST_KEY", "sekrit")
    with ScriptedChatServer([Reply(content='  "A hallway with oak floors and white walls."  ')]) as srv:
        text = VLMPromptWriter(_client(srv)).describe(_img(0.2), _img(0.8))
    assert text == "A hallway with oak floors and white walls."
    (req,) = srv.requests
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["Authorization"] == "Bearer sekrit"
    body = req["body"]
    assert body["model"] == "test-model" and body["messages"][0]["role"] == "system"
    parts = body["messages"][1]["content"]
    assert [p["type"] for p in parts] == ["text", "image_url", "image_url"]
    for p in parts[1:]:
        url = p["image_url"]["url"]
        assert url.startswith("data:image/png;base64,")
        assert base64.b64decode(url.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def test_judge_parses_plain_and_fenced_json():
    replies = [Reply(content='{"score": 7, "reason": "continues both"}'),
               Reply(content='Sure!\n```json\n{"score": 2.5, "reason": "wrong room"}\n```')]
    with ScriptedChatServer(replies) as srv:
        cards = VLMJudge(_client(srv)).score(_img(), _img(), [_img(0.1), _img(0.9)])
    assert [c.total for c in cards] == [0.7, 0.25]
    assert cards[1].details["reason"] == "wrong room"
    assert len(srv.requests[0]["body"]["messages"][1]["content"]) == 4  # text + A + B + candidate


@pytest.mark.parametrize("content,fragment", [
    ("I think it is quite good, maybe a seven.", "not the JSON"),
    ('{"verdict": "good"}', "no numeric score"),
    ('{"score": 42}', "outside 0-10"),
])
def test_judge_rejects_answers_that_do_not_parse(content, fragment):
    with ScriptedChatServer([Reply(content=content)]) as srv:
        with pytest.raises(VLMError) as err:
            VLMJudge(_client(srv)).score(_img(), _img(), [_img()])
    assert fragment in str(err.value)


def test_server_errors_are_retried_then_succeed():
    with ScriptedChatServer([Reply(503, raw="busy"), Reply(429, raw="slow down"), Reply(content="a porch")]) as srv:
        assert VLMPromptWriter(_client(srv)).describe(_img(), _img()) == "a porch"
    assert len(srv.requests) == 3


def test_persistent_server_errors_give_one_clear_error():
    with ScriptedChatServer([Reply(500, raw="boom")] * 3) as srv:
        with pytest.raises(VLMError) as err:
            VLMPromptWriter(_client(srv)).describe(_img(), _img())
    assert "after 3 attempts" in str(err.value) and "HTTP 500" in str(err.value)


def test_client_errors_are_not_retried():
    with ScriptedChatServer([Reply(401, raw='{"error": "bad key"}')]) as srv:
        with pytest.raises(VLMError) as err:
            VLMPromptWriter(_client(srv)).describe(_img(), _img())
    assert "HTTP 401" in str(err.value) and "bad key" in str(err.value)
    assert len(srv.requests) == 1


def test_timeouts_and_malformed_bodies():
    with ScriptedChatServer([Reply(content="late", delay_s=1.5)]) as srv:
        with pytest.raises(VLMError) as err:
            VLMPromptWriter(_client(srv, timeout_s=0.3, retries=0)).describe(_img(), _img())
    assert "no answer within" in str(err.value)
    with ScriptedChatServer([Reply(raw="<html>not json</html>")]) as srv:
        with pytest.raises(VLMError) as err:
            VLMPromptWriter(_client(srv)).describe(_img(), _img())
    assert "unexpected reply" in str(err.value)


def test_unreachable_server():
    client = ChatClient("http://127.0.0.1:9/v1", "m", retries=0, timeout_s=1.0)
    with pytest.raises(VLMError) as err:
        client.chat("s", "t", [])
    assert "cannot reach" in str(err.value)


def test_registry_builds_vlm_roles_from_config():
    with ScriptedChatServer([Reply(content="a stairwell")]) as srv:
        cfg = load_config("cpu", overrides=[f'prior_settings.vlm.base_url="{srv.base_url}"', 'prior_settings.vlm.model="qwen"'],
                          priors=["prompt=vlm", "judge=vlm"])
        priors = build_priors(cfg)
        assert priors.prompt.describe(_img(), _img()) == "a stairwell"
        assert isinstance(priors.judge, VLMJudge)


def test_parse_json_answer_finds_the_object():
    assert parse_json_answer('noise {"a": {"b": 1}} tail') == {"a": {"b": 1}}
