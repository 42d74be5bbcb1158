"""Readers, writers and table schemas for recordings and stage outputs."""
