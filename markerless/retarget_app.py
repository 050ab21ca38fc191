"""``markerless retarget`` for the CLI: resolves the default character and runs
:func:`retarget.command.retarget_command`.

Without ``--target`` the default character is :func:`markerless.default_character.default_character`
(the synthetic rig's skinned body with the Candide face, one morph target per animation unit of
``face.json``), built for the source's skeleton; it lives here because ``retarget`` may not import
``markerless``.
"""

from __future__ import annotations

__all__ = ["run"]


def _builder(skeleton, face_units):
    from markerless.default_character import default_character

    return default_character(skeleton, face_units=face_units)


def run(body, face=None, target=None, map_path=None, output=None, bvh=None, fps=None, print_map=False, **options) -> dict:
    """Retarget ``body`` (body.json or .bvh) and ``face`` (face.json) onto ``target`` (or the
    default character) and write ``output`` (.glb) and ``bvh``.

    Parameters and the returned summary are those of :func:`retarget.command.retarget_command`;
    ``options`` are passed on (``interpolation``, ``bounds``, ``reduce``, ``contacts``,
    ``ik_method``, ``face_map``).

    Raises
    ------
    capture.errors.MarkerlessError
        Bad input (exit code 2); no output file is left behind.
    """
    from retarget.command import retarget_command

    return retarget_command(body, face=face, target=target, map_path=map_path, output=output, bvh=bvh, fps=fps,
                            print_map=print_map, default_character=None if target is not None else _builder, **options)
