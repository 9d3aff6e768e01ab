"""One router per resource; ``responses`` say every status a route really returns."""

from app.service.schemas import Problem

AUTH = {401: {"model": Problem, "description": "missing or wrong token"}}
NOT_FOUND = {404: {"model": Problem, "description": "no such session, or it has none of this yet"}}
CONFLICT = {409: {"model": Problem, "description": "the session is not in a state that allows this"}}
INVALID = {422: {"model": Problem, "description": "a value is invalid; the message names it and its range"}}
