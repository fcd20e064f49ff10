"""The bag schema as data, and bags of it: the writer, the streaming readers, the whole-bag inspection."""
