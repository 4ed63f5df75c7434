#version 330 core
// Shows an image over the current viewport, nearest-neighbour: a CPU picture (the implicit
// render, row 0 at its top: flip = 1), so a low-resolution render looks as coarse as it
// is, or the Renderer's own frame on the window (GL rows, flip = 0; 1:1, pixel-exact).

#if defined VERTEX_SHADER

uniform int flip;
out vec2 v_uv;

void main() {
    vec2 corner = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    v_uv = 0.5 * (corner + 1.0);
    if (flip == 1) v_uv.y = 1.0 - v_uv.y;
    gl_Position = vec4(corner, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER

in vec2 v_uv;
uniform sampler2D image;
out vec4 frag;

void main() {
    frag = vec4(texture(image, v_uv).rgb, 1.0);
}

#endif
