"""Judgement of a run: metrics, tracking metrics, the verdict."""
