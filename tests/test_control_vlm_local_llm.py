"""End to end: the VLM scheduler against a real small language model behind llama.cpp's OpenAI-compatible server.

Slow (the server loads a model) and needs a separate environment: see ``tempovla.control.local_llm``.
"""

import numpy as np
import pytest

from tempovla.control.local_llm import LocalLLMServer, llm_python
from tempovla.control.schedulers import ChunkContext
from tempovla.control.vlm import VLMScheduler

pytestmark = [pytest.mark.slow, pytest.mark.skipif(llm_python() is None, reason="TEMPOVLA_LLM_PYTHON not set")]

ALLOWED = (0.75, 1.0, 1.25, 1.5)


def contexts(n):
    obs = {"robot0_eef_pos": np.array([0.05, -0.1, 0.25])}
    return [
        ChunkContext(
            step=5 * i,
            chunk=i,
            obs=obs,
            instruction="pick up the alphabet soup and place it in the basket",
            history=(1.0,) * i,
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def server():
    with LocalLLMServer() as srv:
        # One warm-up request: the first prompt of a fresh server pays for loading the weights into the cache.
        VLMScheduler(base_url=srv.base_url, allowed=ALLOWED, timeout=120, constrain="grammar").speed(contexts(1)[0])
        yield srv


def test_grammar_constrained_answers_are_allowed_speeds(server):
    sched = VLMScheduler(
        base_url=server.base_url, model="smollm2", allowed=ALLOWED, every=1, timeout=60, constrain="grammar"
    )
    speeds = [sched.speed(c) for c in contexts(4)]
    stats = sched.stats()
    assert stats["answers"] == 4 and stats["fault_count"] == 0, stats
    assert set(speeds) <= set(ALLOWED)
    assert 0 < stats["mean_latency_s"] < 60


def test_unconstrained_prose_is_counted_as_a_fault_and_the_rollout_goes_on(server):
    sched = VLMScheduler(
        base_url=server.base_url, model="smollm2", allowed=ALLOWED, every=1, timeout=60, fallback=1.0, max_tokens=24
    )
    speeds = [sched.speed(c) for c in contexts(3)]
    stats = sched.stats()
    assert stats["requests"] == 3 and stats["answers"] + stats["fault_count"] == 3
    assert all(s in ALLOWED for s in speeds)
