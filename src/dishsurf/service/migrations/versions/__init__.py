"""The revisions, oldest first: 0001 the first schema, 0002 the worker's attempts,
0003 epoch times as canonical UTC text."""
