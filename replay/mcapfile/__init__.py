"""The flight MCAP file: container, table codec, flight schema, writer and reader."""
