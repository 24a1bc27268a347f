"""Frames: the DBC codec with AUTOSAR E2E, log readers and writers, the live runner and replay."""
