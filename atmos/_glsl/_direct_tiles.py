"""The tiles of the tables mode's split draws: which screen tiles hold a pixel to integrate directly.

The split draws (atmos._gl.render_glsl, the viewer) draw the image in two: the lookup of every
pixel (``SKY_VIEW_PASS 1``), which flags the pixels whose texels straddle the planet's shadow as
their depth, and then the direct integral of only those (``SKY_VIEW_PASS 2``) under the depth
test. llvmpipe skips the shading of a group of pixels that all fail an early depth test;
SwiftShader does not: it shades every pixel a draw covers, and a full-screen second draw cost it
a direct march of the whole image (at 480×270 on the ground ~0.4 s against the lookup's ~20 ms,
though hardly a pixel is flagged). So for SwiftShader (the viewer's split draws, and
``render_glsl(direct_tiles=True)``) the second draw covers only :data:`DIRECT_TILE` ×
:data:`DIRECT_TILE` pixel tiles that hold a flagged pixel:

1. the lookup also writes its flag into the alpha of its transmittance attachment (0 where the
   pixel is to be integrated directly, 1 elsewhere: what the attachment's alpha otherwise holds);
2. the **tiles pass** (:func:`generate_direct_tiles_shader` ``"tiles"``), one fragment per tile of
   a :func:`direct_tile_grid` target, writes 1 where any of its pixels' alphas is below 1;
3. the second draw is instanced, two triangles a tile, with the **tile vertex shader**
   (``"vertex"``), which places a flagged tile's square at depth 0.5 and sends every other tile
   outside the clip volume; within a flagged tile the depth test passes only the flagged pixels,
   and their direct integral writes the alpha back to 1.

On llvmpipe the full-screen second draw is the faster: the tiles pass is one more pass that its
threads finish before the next begins (at 1280×720 on two cores, ~5 ms a frame more from space).
"""

from __future__ import annotations

from .._errors import InputError
from ._source import _VERSION

#: The side of a tile of the split draws' second draw, in pixels.
DIRECT_TILE = 16

_PRECISION = {"glsl": "", "webgl": "precision highp float;\nprecision highp int;\nprecision highp sampler2D;\n"}

_TILES_FRAGMENT = """
// The tiles pass (atmos._glsl._direct_tiles): fragment (i + 1/2, j + 1/2) of a ceil(width / DIRECT_TILE) x
// ceil(height / DIRECT_TILE) target is tile (i, j) of the image, pixels DIRECT_TILE (i, j) to DIRECT_TILE (i, j)
// + DIRECT_TILE - 1 (clamped to the image); it is 1 where any of them is to be integrated directly (the lookup
// wrote 0 into its transmittance's alpha), 0 elsewhere.
#define DIRECT_TILE {tile}
uniform sampler2D u_image_transmittance;  // the lookup's transmittance attachment
uniform vec2 u_resolution;  // the image's size in pixels (width, height)
layout(location = 0) out vec4 direct_tile;

void main() {{
  ivec2 last = ivec2(u_resolution) - 1;
  ivec2 first = ivec2(gl_FragCoord.xy) * DIRECT_TILE;
  float flagged = 0.0;
  for (int j = 0; j < DIRECT_TILE; ++j) {{
    for (int i = 0; i < DIRECT_TILE; ++i) {{
      flagged = max(flagged, 1.0 - texelFetch(u_image_transmittance, min(first + ivec2(i, j), last), 0).a);
    }}
  }}
  direct_tile = vec4(flagged > 0.0 ? 1.0 : 0.0, 0.0, 0.0, 1.0);
}}
"""

_TILES_VERTEX = """
// The split draws' second draw over the tiles (atmos._glsl._direct_tiles): instance k is tile (k mod columns, k / columns) of
// u_direct_tiles (the tiles pass's), vertex v (0..5) a corner of its two triangles. A flagged tile is its square
// of pixels at depth 0.5 (z = 0, as the full-screen triangle's), clamped to the image; any other is sent outside
// the clip volume, where nothing of it is rasterised.
#define DIRECT_TILE {tile}
uniform sampler2D u_direct_tiles;
uniform vec2 u_resolution;  // the image's size in pixels (width, height)

void main() {{
  ivec2 columns_rows = textureSize(u_direct_tiles, 0);
  ivec2 tile = ivec2(gl_InstanceID % columns_rows.x, gl_InstanceID / columns_rows.x);
  // Corners (0, 0) (1, 0) (0, 1) and (0, 1) (1, 0) (1, 1): both triangles counter-clockwise.
  int v = gl_VertexID;
  ivec2 corner = ivec2(v == 1 || v == 4 || v == 5 ? 1 : 0, v == 2 || v == 3 || v == 5 ? 1 : 0);
  vec2 pixel = min(vec2((tile + corner) * DIRECT_TILE), u_resolution);
  bool flagged = texelFetch(u_direct_tiles, tile, 0).r > 0.0;
  gl_Position = flagged ? vec4(pixel / u_resolution * 2.0 - 1.0, 0.0, 1.0) : vec4(2.0, 2.0, 2.0, 1.0);
}}
"""


def direct_tile_grid(width: int, height: int) -> tuple[int, int]:
    """(columns, rows) of :data:`DIRECT_TILE`-pixel tiles that cover a ``width`` × ``height`` image.

    >>> direct_tile_grid(1280, 720), direct_tile_grid(480, 270)
    ((80, 45), (30, 17))
    """
    return -(-width // DIRECT_TILE), -(-height // DIRECT_TILE)


def generate_direct_tiles_shader(target: str, stage: str) -> str:
    """GLSL source of one stage of the split draws' tiles (see the module's docstring).

    Parameters
    ----------
    target
        ``"glsl"`` or ``"webgl"``.
    stage
        ``"tiles"``: the tiles pass, drawn over the full-screen triangle into :func:`direct_tile_grid`
        texels, reading the lookup's transmittance attachment as ``u_image_transmittance`` and the
        image's size as ``u_resolution``. ``"vertex"``: the vertex shader of the second draw
        (``generate_shader(target, mode="tables")`` under ``#define SKY_VIEW_PASS 2``) instanced over
        the tiles, reading the tiles pass's texture as ``u_direct_tiles``.

    Examples
    --------
    >>> "gl_InstanceID" in generate_direct_tiles_shader("webgl", "vertex")
    True
    """
    if target not in _VERSION:
        raise InputError("--target", f"the tiles pass exists for the glsl and webgl targets, not {target!r}")
    sources = {"tiles": _TILES_FRAGMENT, "vertex": _TILES_VERTEX}
    if stage not in sources:
        raise InputError("stage", f"must be one of {', '.join(sources)}, got {stage!r}")
    return _VERSION[target] + "\n" + _PRECISION[target] + sources[stage].format(tile=DIRECT_TILE)
