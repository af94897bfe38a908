"""Atari from pixels (ALE/*-v5): CNN-encoded 84×84 frames, discrete actions, RAM-scripted players."""


def register(registry) -> None:
    # its simulator is the [atari] extra's: without it the suite is listed and says how to install it
    registry.requires(("ale_py", "cv2"),
                      'pip install "qdffdt-bench[atari]" (in a clone: pip install -e ".[atari]")')
    registry.suites.add("atari", "qdffdt_atari.suite:AtariSuite")
