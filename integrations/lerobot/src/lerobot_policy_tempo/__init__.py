"""tempovla's speed-controllable policies as a LeRobot plugin: ``pi05_tempo`` and ``smolvla_tempo``.

LeRobot's ``register_third_party_plugins()`` imports every installed distribution whose name starts with
``lerobot_policy_``; importing this package registers the two config classes (``--policy.type=pi05_tempo``), whose
modules follow LeRobot's naming convention (``configuration_X`` -> ``modeling_X.<Name>Policy``,
``processor_X.make_<type>_pre_post_processors``), and, under ``lerobot-train``, installs the VSTA dataset hook
(:mod:`lerobot_policy_tempo.train_hook`).
"""

from lerobot_policy_tempo.configuration_pi05_tempo import PI05TempoConfig
from lerobot_policy_tempo.configuration_smolvla_tempo import SmolVLATempoConfig
from lerobot_policy_tempo.dataset import VSTADataset
from lerobot_policy_tempo.train_hook import install_train_hook

__version__ = "0.1.0"
__all__ = ["PI05TempoConfig", "SmolVLATempoConfig", "VSTADataset", "install_train_hook"]

install_train_hook()
