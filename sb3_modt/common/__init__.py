"""Shared parts: transformer, heads, policy, inference context, the offline algorithm base."""
