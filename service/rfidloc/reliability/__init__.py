"""Reliability and security harness: real processes, hostile payloads, long runs."""
