"""The body-as-head executor: a fixed camera's looks done by turning the base; see :mod:`.service`."""
from services.body_head.service import BodyHead, BodyHeadParams  # noqa: F401
