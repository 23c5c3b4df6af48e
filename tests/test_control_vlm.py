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
    ("text", "value"),
    [
        # a bare number
        ("1.25", 1.25),
        (" 1.5x ", 1.5),
        ('"0.75"', 0.75),
        ("`1.25`", 1.25),
        ("1.", 1.0),
        # JSON: a one-key object, or a speed field among others (a response_format structured output)
        ('{"speed": 1}', 1.0),
        ('{"answer": 1.25}', 1.25),
        ('{"phase": "free-space transit", "speed": 1.5}', 1.5),
        ('{"phase":"grasp","speed":0.75}', 0.75),
        ('{"Speed": "1.25x", "reason": "aligning above the bowl"}', 1.25),
        ('{"decision": {"phase": "transit", "speed": 1.5}}', 1.5),
        ('```json\n{"phase": "release", "speed": 0.75}\n```', 0.75),
        # a sentence naming one allowed speed (repeating it is still one)
        ("Phase: free-space transit. Speed: 1.5x", 1.5),
        ("speed 1.25 please", 1.25),
        ("I will go with 1.5\u00d7.", 1.5),
        ("Speed: 0.75x. I chose 0.75 because the gripper is closing.", 0.75),
        ("gpt-4o picks 1.25", 1.25),  # a digit inside a word is not a number
    ],
)
def test_parse_accepts_an_answer_naming_one_allowed_speed(text, value):
    assert parse_speed_answer(text, ALLOWED) == value


@pytest.mark.parametrize(
    ("text", "kind", "detail"),
    [
        ("", "refusal", "empty answer"),
        (None, "refusal", "empty answer"),
        ("fast", "garbage", "no speed in the answer"),
        ("1.25, 1.5", "garbage", "2 different numbers"),
        ("I think 1.25 or maybe 1.5", "garbage", "2 different numbers"),
        ("1.5x is too fast, use 1", "garbage", "2 different numbers"),
        ("0.75-1.25", "garbage", "2 different numbers"),
        ("Phase 2: transit. Speed: 1.5x", "garbage", "2 different numbers"),
        ("3", "garbage", "speed 3 is not one of the allowed 0.75, 1, 1.25, 1.5"),
        ("Speed: 2x", "garbage", "speed 2 is not one of the allowed"),
        ('{"phase": "transit", "speed": 2}', "garbage", "speed 2 is not one of the allowed"),
        ("-1", "garbage", "speed -1 is not one of the allowed"),
        ('{"phase": "transit", "confidence": 0.9}', "garbage", "without a 'speed' field"),
        ('{"speed": true}', "garbage", "not a speed"),
        ("[1.5]", "garbage", "not a speed"),
        ("null", "garbage", "not a speed"),
    ],
)
def test_parse_refuses_the_ambiguous_and_the_not_allowed(text, kind, detail):
    with pytest.raises(VLMFault) as err:
        parse_speed_answer(text, ALLOWED)
    assert err.value.kind == kind and detail in err.value.detail


def test_a_cooperative_model_that_reasons_first_gives_no_faults(server):
    """22 answers in the two styles people prompt for (JSON with the phase, a sentence), as a cooperative
    chat-completions server returns them: every one is applied, none is a fault."""
    phases = [("free-space transit", 1.5), ("fine alignment above the object", 0.75), ("grasping", 0.75)]
    phases += [("carrying the grasped object", 1.25), ("placing", 1.0)]
    expected = [phases[i % len(phases)][1] for i in range(22)]
    for i in range(22):
        phase, speed = phases[i % len(phases)]
        spelled = {0.75: "0.75", 1.0: "1", 1.25: "1.25", 1.5: "1.5"}[speed]
        server.script.append(
            f'{{"phase": "{phase}", "speed": {spelled}}}' if i % 2 == 0 else f"Phase: {phase}. Speed: {spelled}x"
        )
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, every=1, fallback=1.0)
    applied = [sched.speed(ctx(chunk)) for chunk in range(22)]
    stats = sched.stats()
    assert stats["requests"] == 22 and stats["answers"] == 22 and stats["fault_count"] == 0
    assert stats["decisions"] == expected and applied == expected


def test_an_ambiguous_answer_is_a_fault_and_falls_back(server):
    server.script = ["Speed: 1.5x", "Phase: grasp. Speed 0.75x, or 1x to be safe", '{"speed": 1.25}']
    sched = VLMScheduler(base_url=server.base_url, allowed=ALLOWED, every=1, fallback=1.0)
    assert [sched.speed(ctx(chunk)) for chunk in range(3)] == [1.5, 1.0, 1.25]
    assert sched.stats()["faults"]["garbage"] == 1 and sched.stats()["decisions"] == [1.5, None, 1.25]


def test_the_prompt_spells_speeds_as_the_text_prefix_does(server):
    from tempovla.common import format_speed

    allowed = (0.5, 0.75, 1.0, 1.33333, 2.0)
    sched = VLMScheduler(base_url=server.base_url, allowed=allowed, every=1, constrain="grammar")
    server.answer = "1.3333"
    assert sched.speed(ctx(0, history=(1.0, 2.0))) == 1.33333
    body = server.requests[0]["body"]
    prompt = body["messages"][0]["content"]
    assert "Allowed speeds: 0.5, 0.75, 1, 1.3333, 2" in prompt and "(oldest first): 1, 2" in prompt
    assert body["grammar"] == 'root ::= "0.5" | "0.75" | "1" | "1.3333" | "2"'
    assert [format_speed(a) for a in allowed] == ["0.5", "0.75", "1", "1.3333", "2"]
    with pytest.raises(ValueError, match=r"1\.33331 and 1\.33332 are both '1\.3333' in the prompt"):
        VLMScheduler(base_url=server.base_url, allowed=(1.0, 1.33331, 1.33332))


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
