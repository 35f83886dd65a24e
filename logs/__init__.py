"""MCAP logging for the whole stack: topics and schemas, recorder, reader, recovery."""
