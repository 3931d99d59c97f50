"""Benchmarks (`make bench`): each module measures one target against its baseline in the same run."""
