"""XML parsed with the source line of every element, for error messages that point into the file."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from xml.parsers import expat

from armsearch.pomdp.errors import FormatError


def parse_xml_lines(data: bytes, source: str) -> tuple[ET.Element, dict[int, int]]:
    """Parse XML, returning the root and the line of each element (keyed by ``id(element)``)."""
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate()
    parser.buffer_text = True
    lines: dict[int, int] = {}

    def start(tag: str, attributes: dict[str, str]) -> None:
        lines[id(builder.start(tag, attributes))] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise FormatError(f"malformed XML: {expat.errors.messages[exc.code]}", source=source,
                          line=exc.lineno) from exc
    return builder.close(), lines

