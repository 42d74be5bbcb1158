"""exo-lbd: learning by demonstration for the NESM exoskeleton (Lauretti et al.)."""
