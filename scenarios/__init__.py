"""Runnable experiments: the pickup scenario (proactive vs reactive tele-operation)."""
