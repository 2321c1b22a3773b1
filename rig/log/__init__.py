"""The run log: topics and schemas, the MCAP record layer, the recorder, the reader, recover, export."""
