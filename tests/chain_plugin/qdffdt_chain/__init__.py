"""A 5-state chain MDP as a qdffdt-bench domain plugin (written from docs/plugins.md)."""


def register(registry) -> None:
    registry.suites.add("chain", "qdffdt_chain.suite:ChainSuite")
