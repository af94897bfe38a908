"""Example plugin: registers the ``corridor`` suite. Nothing heavy is imported here."""


def register(registry) -> None:
    registry.suites.add("corridor", "qdffdt_corridor.suite:CorridorSuite")
