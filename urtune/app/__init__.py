"""The application: the CLI, its commands, progress, the summary, the report and the export.
It sits on top of the engine and the method; nothing below imports it."""
