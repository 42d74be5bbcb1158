"""Thin stage entry points: read params, call library code, write outs, metrics, recordings."""
