"""The QDFFDT algorithm: losses (how), the learner and trainer (when), variants (presets)."""
