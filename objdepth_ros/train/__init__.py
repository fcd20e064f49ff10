"""Trainer and schedules."""
