"""Reliability and security harness (issue 7): real processes, hostile payloads, long runs."""
