"""Parts as data: the part-and-board file format and the shipped parts (``*.json``)."""

from workcell.parts.part_file import (
    BUILTIN_PARTS,
    FORMAT,
    Part,
    PartError,
    builtin_part,
    builtin_part_path,
    load_part,
    parse_part,
    part_hash,
    part_json,
)

__all__ = [
    "BUILTIN_PARTS",
    "FORMAT",
    "Part",
    "PartError",
    "builtin_part",
    "builtin_part_path",
    "load_part",
    "parse_part",
    "part_hash",
    "part_json",
]
