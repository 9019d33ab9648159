"""One module per paper experiment: ``run(config, rng) -> Result``; the demo registry lives here."""
