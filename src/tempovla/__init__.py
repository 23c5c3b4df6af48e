"""tempovla: speed-controllable robot imitation-learning and VLA policies (TempoVLA).

``import tempovla`` stays light (numpy only); heavy parts (simulator, torch) live in sub-packages imported on demand.
"""

__version__ = "0.1.0"
