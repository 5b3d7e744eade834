"""The engine: the driver contract and its use — the session, taps, the phases and the
experiment coroutine that runs the method on any driver. It imports the method, never the app."""
