"""A LeRobot checkpoint behind ``tempovla serve``: ``tempovla serve --lerobot PATH`` (run in the plugin's venv).

:class:`LeRobotChunkModel` gives a LeRobot policy the two things tempovla's server calls on a model: ``config``
(the noise's shape and the cameras) and ``sample_actions(obs, speed=, num_steps=, noise=)``. Everything else (the
websocket, validation, batching, the speed-range rule, seeded noise) is the server's, unchanged, so a LeRobot policy is
served by exactly the protocol a tempovla run is (docs/serve.md).

Observations follow the convention of the checkpoint's input features, decided by their names:

* ``lerobot_libero``: ``observation.images.image`` / ``image2`` (or ``wrist_image``) and an 8-dim
  ``observation.state``, what LeRobot's LIBERO datasets and ``lerobot-eval --env.type=libero`` give a policy. The
  server receives LIBERO's own raw keys (``robot0_eef_pos``, ``robot0_eef_quat``, ``robot0_gripper_qpos``, announced
  as ``state_keys`` so the client composes them) and the cameras as tempovla's simulator renders them, then runs
  LeRobot's own code on them: ``preprocess_observation`` and ``LiberoProcessorStep`` (quaternion to axis-angle, both
  cameras rotated 180 degrees). A checkpoint trained on LeRobot's LIBERO data therefore sees the observation it
  learned from, computed by the same functions as in ``lerobot-eval``.
* ``tempovla``: ``observation.images.agentview_rgb`` / ``eye_in_hand_rgb`` and the simulator's flat ``state``, what
  ``tempovla export`` writes: passed as they are.

Speed: ``pi05_tempo`` / ``smolvla_tempo`` get each request's speed as ``observation.speed`` before their
preprocessor (the text prefix is tokenized there), within ``[min, max]`` of their training speeds under their
``out_of_range`` rule (applied by the server before the model: refused, or clamped and said in the reply). Upstream
``pi05`` / ``smolvla`` have no speed input: they are served at 1x only, any other speed is a ``bad_request``.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: Policy types this adapter serves; the tempo ones take a speed.
TEMPO_TYPES = ("pi05_tempo", "smolvla_tempo")
UPSTREAM_TYPES = ("pi05", "smolvla")
#: The config field holding the number of flow-matching steps, per policy type.
_STEPS_FIELD = {
    "pi05": "num_inference_steps",
    "pi05_tempo": "num_inference_steps",
    "smolvla": "num_steps",
    "smolvla_tempo": "num_steps",
}

#: LeRobot's LIBERO camera names -> the simulator camera tempovla renders for it (LeRobot's own mapping:
#: agentview_image -> image, robot0_eye_in_hand_image -> image2; HuggingFaceVLA/libero calls the wrist camera
#: wrist_image).
LEROBOT_CAMERAS = {"image": "agentview_rgb", "image2": "eye_in_hand_rgb", "wrist_image": "eye_in_hand_rgb"}
#: ``tempovla export`` camera names: the simulator's own keys.
TEMPOVLA_CAMERAS = {"agentview_rgb": "agentview_rgb", "eye_in_hand_rgb": "eye_in_hand_rgb"}
#: LIBERO's raw observation keys LeRobot's LIBERO state is computed from, with their widths (robosuite order:
#: position, quaternion x y z w, the two finger joints).
LEROBOT_STATE_KEYS = (("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2))
#: The raw camera name LeRobot's LIBERO env reads for each of tempovla's rendered cameras.
_RAW_CAMERA = {"agentview_rgb": "agentview_image", "eye_in_hand_rgb": "robot0_eye_in_hand_image"}


@dataclass(frozen=True)
class AdapterConfig:
    """What tempovla's inference thread reads of a model's config.

    Attributes:
        horizon: the noise's chunk length (the policy's ``chunk_size``).
        action_dim: the noise's width: the policy's padded ``max_action_dim``, not the served action's width (the
            flow integrates padded actions and drops the padding at the end).
        image_keys: the wire cameras (``images/<key>``), in the simulator's names.
    """

    horizon: int
    action_dim: int
    image_keys: tuple[str, ...]


def observation_convention(input_features: dict[str, Any]) -> str:
    """``lerobot_libero`` or ``tempovla`` from the names of a checkpoint's input features (a one-line error if they
    mix both or name a camera neither knows)."""
    cams = [k.removeprefix("observation.images.") for k in input_features if k.startswith("observation.images.")]
    if not cams:
        raise ValueError("the checkpoint reads no camera (observation.images.*): LIBERO policies here need one")
    if all(c in LEROBOT_CAMERAS for c in cams):
        return "lerobot_libero"
    if all(c in TEMPOVLA_CAMERAS for c in cams):
        return "tempovla"
    known = sorted({*LEROBOT_CAMERAS, *TEMPOVLA_CAMERAS})
    raise ValueError(
        f"camera features {cams} are neither LeRobot's LIBERO names nor tempovla's; expected observation.images.<one "
        f"of {', '.join(known)}> (all from one convention)"
    )


class LeRobotChunkModel:
    """A LeRobot policy with its pre/post-processors as a chunk model for :class:`tempovla.serve.server.PolicyServer`.

    Args:
        policy: a loaded LeRobot policy (``pi05_tempo``, ``smolvla_tempo``, ``pi05`` or ``smolvla``), in eval mode.
        preprocessor: its ``policy_preprocessor`` pipeline (normalization, tokenization; the speed step for tempo).
        postprocessor: its ``policy_postprocessor`` pipeline (unnormalization).
    """

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        self.policy = policy.eval()
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        c = policy.config
        self.type = c.type
        if self.type not in TEMPO_TYPES + UPSTREAM_TYPES:
            served = ", ".join(TEMPO_TYPES + UPSTREAM_TYPES)
            raise ValueError(f"policy type {self.type!r} is not served here; expected one of {served}")
        self.tempo = self.type in TEMPO_TYPES
        features = dict(c.input_features)
        self.convention = observation_convention(features)
        table = LEROBOT_CAMERAS if self.convention == "lerobot_libero" else TEMPOVLA_CAMERAS
        # feature name -> simulator camera, in the checkpoint's order
        self.cameras = {
            k: table[k.removeprefix("observation.images.")] for k in features if k.startswith("observation.images.")
        }
        shapes = sorted({tuple(features[k].shape) for k in self.cameras})
        if len(shapes) != 1 or len(shapes[0]) != 3 or shapes[0][1] != shapes[0][2]:
            # tempovla's simulator renders every camera at one square size
            raise ValueError(f"cameras {list(self.cameras)} must share one square (3, H, H) shape, got {shapes}")
        self.image_size = int(shapes[0][1])
        state = features.get("observation.state")
        if state is None:
            raise ValueError("the checkpoint reads no observation.state")
        self.policy_state_dim = int(state.shape[0])
        if self.convention == "lerobot_libero" and self.policy_state_dim != 8:
            raise ValueError(
                f"observation.state has {self.policy_state_dim} dims; LeRobot's LIBERO state has 8 (eef position, "
                "axis-angle, gripper)"
            )
        self.action_dim = int(c.output_features["action"].shape[0])
        self.config = AdapterConfig(
            horizon=int(c.chunk_size),
            action_dim=int(c.max_action_dim),
            image_keys=tuple(dict.fromkeys(self.cameras.values())),
        )
        self.steps_field = _STEPS_FIELD[self.type]
        if self.convention == "lerobot_libero":
            from lerobot.processor import LiberoProcessorStep, PolicyProcessorPipeline

            self.env_preprocessor = PolicyProcessorPipeline(steps=[LiberoProcessorStep()])

    # ------------------------------------------------------------------------------------------------ metadata
    @property
    def state_keys(self) -> list[list[Any]] | None:
        """The observation keys the wire ``state`` is composed of (None: the simulator's flat ``state``)."""
        return [list(k) for k in LEROBOT_STATE_KEYS] if self.convention == "lerobot_libero" else None

    @property
    def wire_state_dim(self) -> int:
        return sum(w for _, w in LEROBOT_STATE_KEYS) if self.convention == "lerobot_libero" else self.policy_state_dim

    def speeds(self) -> tuple[list[float], list[float], str]:
        """(training speeds, speed range, out-of-range rule): an upstream policy is a 1x policy."""
        if not self.tempo:
            return [1.0], [1.0, 1.0], "error"
        speeds = sorted(float(s) for s in self.policy.config.speeds)
        return speeds, [speeds[0], speeds[-1]], self.policy.config.out_of_range

    def metadata(self, path: str | Path, checkpoint: str | None) -> dict[str, Any]:
        """:func:`tempovla.serve.server.model_metadata`'s fields, plus what a LeRobot policy needs of a client."""
        c = self.policy.config
        speeds, speed_range, rule = self.speeds()
        return {
            "run": Path(path).name,
            "checkpoint": checkpoint,
            "policy_type": self.type,
            "layout": getattr(c, "vsta_layout", "libero"),
            "training_speeds": speeds,
            "horizon": int(c.chunk_size),
            "action_dim": self.action_dim,
            "state_dim": self.wire_state_dim,
            "state_keys": self.state_keys,
            "image_keys": list(self.config.image_keys),
            "image_size": self.image_size,
            "observation_convention": self.convention,
            # what the policy itself is fed: its feature name -> the simulator camera it is computed from
            "cameras": dict(self.cameras),
            "conditioning": getattr(c, "conditioning", None),
            "speed_range": speed_range,
            "out_of_range": rule,
            "num_inference_steps": int(getattr(c, self.steps_field)),
        }

    # ------------------------------------------------------------------------------------------------ inference
    def observation(self, obs: dict[str, Any]) -> dict[str, Any]:
        """The server's batch (``state`` (B, S), ``images/<key>`` (B, H, W, 3) uint8, ``instruction``) as the raw
        LeRobot batch its preprocessor takes."""
        state = torch.as_tensor(np.asarray(obs["state"], dtype=np.float32))
        if self.convention == "tempovla":
            batch = {"observation.state": state}
            for feature, cam in self.cameras.items():
                img = torch.from_numpy(np.ascontiguousarray(obs[f"images/{cam}"]))
                batch[feature] = img.permute(0, 3, 1, 2).float() / 255
        else:
            from lerobot.envs.utils import preprocess_observation

            # tempovla's simulator flips robosuite's upside-down render once ([::-1]); undo it so LeRobot's own
            # LiberoProcessorStep starts from the raw render, as in lerobot-eval.
            pixels = {
                feature.removeprefix("observation.images."): np.ascontiguousarray(obs[f"images/{cam}"][:, ::-1])
                for feature, cam in self.cameras.items()
            }
            robot_state = {
                "eef": {"pos": state[:, 0:3].numpy(), "quat": state[:, 3:7].numpy()},
                "gripper": {"qpos": state[:, 7:9].numpy()},
            }
            batch = self.env_preprocessor(preprocess_observation({"pixels": pixels, "robot_state": robot_state}))
        batch["task"] = list(obs["instruction"])
        return batch

    @contextlib.contextmanager
    def _num_steps(self, num_steps: int | None) -> Iterator[None]:
        # LeRobot reads the number of flow steps from its config at call time; only the inference thread calls.
        c = self.policy.config
        saved = getattr(c, self.steps_field)
        if num_steps is not None:
            setattr(c, self.steps_field, int(num_steps))
        try:
            yield
        finally:
            setattr(c, self.steps_field, saved)

    @torch.no_grad()
    def sample_actions(
        self,
        obs: dict[str, Any],
        *,
        speed: torch.Tensor,
        num_steps: int | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B, chunk_size, action_dim)`` unnormalized actions, each sample at its own speed.

        Args:
            obs: the server's batch (see :meth:`observation`).
            speed: ``(B,)`` speeds, already within the policy's range (the server applied its rule).
            num_steps: flow-matching steps (None: the checkpoint's).
            noise: ``(B, chunk_size, max_action_dim)`` starting noise (None: the policy draws its own).
        """
        speed = torch.as_tensor(speed, dtype=torch.float32).reshape(-1)
        if not self.tempo and not bool(torch.all(speed == 1.0)):
            # the server refuses it first (speed_range [1, 1]); this guards a direct caller
            raise ValueError(f"an upstream {self.type} policy has no speed input: 1x only, got {speed.tolist()}")
        batch = self.observation(obs)
        if self.tempo:
            batch["observation.speed"] = speed  # before the preprocessor: the text prefix is tokenized there
        batch = self.preprocessor(batch)
        device = next(self.policy.parameters()).device
        with self._num_steps(num_steps):
            kwargs = {} if noise is None else {"noise": noise.to(device)}
            actions = self.policy.predict_action_chunk(batch, **kwargs)
        return self.postprocessor(actions).detach().cpu().float()


def checkpoint_fingerprint(path: str | Path) -> str:
    """``<dir name>:<fingerprint of model.safetensors>``, as tempovla fingerprints its own checkpoints."""
    from tempovla.common import weights_fingerprint

    path = Path(path)
    return f"{path.name}:{weights_fingerprint(path / 'model.safetensors')}"


def load_lerobot_model(path: str | Path, *, device: str = "cpu") -> LeRobotChunkModel:
    """Load a LeRobot checkpoint directory (``config.json``, ``model.safetensors``, the saved processors)."""
    path = Path(path)
    if not (path / "config.json").is_file() or not (path / "model.safetensors").is_file():
        raise ValueError(
            f"--lerobot {str(path)!r}: not a LeRobot checkpoint (needs config.json and model.safetensors, such as "
            "outputs/RUN/checkpoints/STEP/pretrained_model)"
        )
    kind = json.loads((path / "config.json").read_text()).get("type")
    if kind not in TEMPO_TYPES + UPSTREAM_TYPES:
        raise ValueError(
            f"--lerobot {str(path)!r}: policy type {kind!r} is not served; expected one of "
            f"{', '.join(TEMPO_TYPES + UPSTREAM_TYPES)}"
        )
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_policy_tempo  # noqa: F401 - registers pi05_tempo / smolvla_tempo
    from lerobot_policy_tempo.train_hook import with_speed_step

    for name in ("policy_preprocessor.json", "policy_postprocessor.json"):
        if not (path / name).is_file():
            raise ValueError(f"--lerobot {str(path)!r}: no {name} (lerobot-train saves it beside the weights)")
    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    policy = get_policy_class(kind).from_pretrained(path, config=config)
    # LeRobot's own loader (what lerobot-eval uses: the right batch / action converters); a tempo policy whose saved
    # preprocessor came from an upstream checkpoint gets the speed step, as under lerobot-eval with the plugin.
    pre, post = make_pre_post_processors(
        config,
        pretrained_path=str(path),
        preprocessor_overrides={"device_processor": {"device": device}},
        postprocessor_overrides={"device_processor": {"device": device}},
    )
    pre, post = with_speed_step(config, pre, post)
    return LeRobotChunkModel(policy.to(device), pre, post)


def load_lerobot_server(path: str | Path, *, device: str = "cpu", **kwargs: Any) -> Any:
    """Load a LeRobot checkpoint once and build its :class:`tempovla.serve.server.PolicyServer` (``kwargs`` go to
    the server), warmed up with one forward pass."""
    from tempovla.serve.server import PolicyServer, _warm_up

    # LeRobot prints progress on stdout while loading; the server's stdout carries one machine-readable line only
    # (the listening address, which scripts and tests read), so that goes to stderr.
    with contextlib.redirect_stdout(sys.stderr):
        model = load_lerobot_model(path, device=device)
    server = PolicyServer(model, model.metadata(path, checkpoint_fingerprint(path)), **kwargs)
    _warm_up(server)
    return server
