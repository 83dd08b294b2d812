"""REST and WebSocket routers, one module per domain; the app factory is ``rfidloc.service.app``."""
