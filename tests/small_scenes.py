"""Small generated scenes the tests share."""

from manylights.scene.mitsuba_xml import parse_scene_string
from manylights.scene.rooms import RoomsSpec, rooms_xml


def small_rooms(width: int, height: int):
    """3 x 3 rooms, 3 x 3 lights each, emitters hidden (the error is the lights' choice)."""
    scene = parse_scene_string(rooms_xml(RoomsSpec(rooms=3, grid=3, width=width,
                                                   height=height)), path="<rooms>")
    scene.hide_emitters = True
    return scene
