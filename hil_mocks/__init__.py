"""Replay backends and device simulators, selected by strings; never imported by drivers."""
