"""The VLM scheduler client against a real HTTP server on loopback (no monkeypatching)."""

import base64
import time

import numpy as np
import pytest

from loopback_chat_server import ChatServer
from tempovla.control.schedulers import ChunkContext
from tempovla.control.vlm import VLMFault, VLMScheduler, encode_png, parse_speed_answer

ALLOWED = (0.75, 1.0, 1.25, 1.5)


def ctx(chunk: int, obs=None, history=()) -> ChunkContext:
    obs = {"robot0_eef_pos": np.array([0.1, 0.2, 0.3])} if obs is None else obs
    return ChunkContext(
        step=5 * chunk, chunk=chunk, obs=obs, instruction="put the soup in the basket", history=tuple(history)
    )


@pytest.fixture
def server():
    with ChatServer() as s:
        yield s


def test_answers_are_applied_every_m_chunks_and_the_request_carries_the_task(server, monkeypatch):
    monkeypatch.setenv("TEMPOVLA_TEST_KEY", "sk-secret-123")
    sched = VLMScheduler(
        base_url=server.base_url, model="m", api_key_env="TEMPOVLA_TEST_KEY", allowed=ALLOWED, every=2, fallback=1.0
    )
    server.answer = "1.5"
    assert sched.speed(ctx(0, history=())) == 1.5
    server.answer = "0.75"
    assert sched.speed(ctx(1, history=(1.5,))) == 1.5  # not asked on odd chunks
    assert sched.speed(ctx(2, history=(1.5, 1.5))) == 0.75
    assert len(server.requests) == 2
    req = server.requests[1]
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["Authorization"] == "Bearer sk-secret-123"
    prompt = req["body"]["messages"][0]["content"]
    assert "put the soup in the basket" in prompt and "0.75, 1, 1.25, 1.5" in prompt and "1.5, 1.5" in prompt
    stats = sched.stats()
    assert stats["answers"] == 2 and stats["fault_count"] == 0 and stats["decisions"] == [1.5, 0.75]
    assert "sk-secret" not in repr(sched) and "sk-secret" not in str(stats)


def test_images_are_sent_as_png_data_urls(server):
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, image_keys=("agentview_rgb",))
    img = np.zeros((8, 8, 3), np.uint8)
    img[2:4, 2:4] = 255
    sched.speed(ctx(0, obs={"agentview_rgb": img}))
    parts = server.requests[0]["body"]["messages"][0]["content"]
    assert parts[0]["type"] == "text"
    url = parts[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    assert base64.b64decode(url.split(",", 1)[1]) == encode_png(img)


@pytest.mark.parametrize(
    ("setup", "kind"),
    [
        ({"status": 500}, "http_error"),
        ({"raw": b"<html>not json</html>"}, "garbage"),
        ({"answer": "I think 1.25 or maybe 1.5"}, "garbage"),
        ({"answer": "2"}, "garbage"),
        ({"refusal": True}, "refusal"),
        ({"delay": 1.5}, "timeout"),
    ],
)
def test_faults_fall_back_and_are_counted(server, setup, kind):
    for key, value in setup.items():
        setattr(server, key, value)
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, fallback=1.0, timeout=0.5, every=1)
    sched._current = 1.5  # a previous answer, to see the fallback replace it
    assert sched.speed(ctx(0)) == 1.0
    assert sched.stats()["faults"][kind] == 1


def test_connection_refused_is_a_fault():
    with ChatServer() as s:
        url = s.base_url
    sched = VLMScheduler(base_url=url, allowed=ALLOWED, fallback=0.75, timeout=1.0, every=1)
    assert sched.speed(ctx(0)) == 0.75
    assert sched.stats()["faults"]["connection_error"] == 1


def test_asynchronous_mode_never_waits_and_applies_at_the_next_boundary(server):
    server.answer = "1.25"
    server.delay = 0.3
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, fallback=1.0, every=1, asynchronous=True)
    t0 = time.perf_counter()
    assert sched.speed(ctx(0)) == 1.0  # request sent, answer not there yet
    assert sched.speed(ctx(1)) == 1.0
    assert time.perf_counter() - t0 < 0.2  # the rollout did not wait for the slow server
    time.sleep(0.5)
    assert sched.speed(ctx(2)) == 1.25  # arrived in between: applied from this boundary on
    sched.close()
    assert sched.stats()["blocked_s"] == 0.0


def test_synchronous_mode_reports_the_time_it_blocked(server):
    server.delay = 0.2
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, every=1)
    sched.speed(ctx(0))
    assert sched.stats()["blocked_s"] >= 0.2


def test_grammar_constraint_is_sent_when_asked(server):
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, constrain="grammar")
    sched.speed(ctx(0))
    assert server.requests[0]["body"]["grammar"] == 'root ::= "0.75" | "1" | "1.25" | "1.5"'


@pytest.mark.parametrize(
    ("text", "value"), [("1.25", 1.25), (" 1.5x ", 1.5), ('"0.75"', 0.75), ('{"speed": 1}', 1.0), ("1.", 1.0)]
)
def test_parse_accepts_one_allowed_number(text, value):
    assert parse_speed_answer(text, ALLOWED) == value


@pytest.mark.parametrize("text", ["", "fast", "1.25, 1.5", "speed 1.25 please", "3", None])
def test_parse_rejects_everything_else(text):
    with pytest.raises(VLMFault):
        parse_speed_answer(text, ALLOWED)


def test_bad_options_are_named(tmp_path):
    with pytest.raises(ValueError, match="every must be >= 1"):
        VLMScheduler(base_url="http://x", every=0)
    with pytest.raises(ValueError, match="does not exist"):
        VLMScheduler(base_url="http://x", prompt_file=tmp_path / "nope.txt")
    with pytest.raises(ValueError, match="constrain"):
        VLMScheduler(base_url="http://x", constrain="regex")


def test_edited_prompt_file_is_used(server, tmp_path):
    path = tmp_path / "p.txt"
    path.write_text("Go {allowed} for {instruction}; history {history}; step {step}.{state}")
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, prompt_file=path)
    sched.speed(ctx(0, obs={}))
    assert server.requests[0]["body"]["messages"][0]["content"] == (
        "Go 0.75, 1, 1.25, 1.5 for put the soup in the basket; history none yet; step 0."
    )


def test_a_prompt_file_that_does_not_format_is_refused_when_built(tmp_path):
    bad = tmp_path / "prompt.txt"
    bad.write_text('Speeds {allowed}, JSON like {"speed": 1}\n')
    with pytest.raises(ValueError, match="does not format"):
        VLMScheduler(base_url="http://127.0.0.1:9", prompt_file=bad)
    good = tmp_path / "good.txt"
    good.write_text('Speeds {allowed}, JSON like {{"speed": 1}} for {instruction}\n')
    assert "Speeds" in VLMScheduler(base_url="http://127.0.0.1:9", prompt_file=good)._template


def test_a_prompt_with_a_format_spec_on_the_step_is_accepted(tmp_path):
    spec = tmp_path / "spec.txt"
    spec.write_text("step {step:04d}: choose from {allowed}\n")
    assert VLMScheduler(base_url="http://127.0.0.1:9", prompt_file=spec)._template.startswith("step {step:04d}")
