"""cuboidmaps.userstudy: question sets, the study web page, response ingestion, scoring."""
from cuboidmaps._subpackage import guard as _guard

_guard(__name__, "userstudy")
