"""API adapters over the batched simulation."""
