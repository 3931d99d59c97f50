"""Reliability tooling: process statistics, soak, fault and network-namespace runs."""
