"""Atari from pixels (ALE/*-v5): CNN-encoded 84×84 frames, discrete actions, RAM-scripted players."""


def register(registry) -> None:
    registry.suites.add("atari", "qdffdt_atari.suite:AtariSuite")
