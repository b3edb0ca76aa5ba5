"""Studies: read decision tables, write JSON + Markdown + PNG reports."""
