"""The serial protocol: schema, generated messages, framing, the link and board commands."""
