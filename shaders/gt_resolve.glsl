#version 330
// The ground-truth renderer's resolve pass (data/gt_render.py MeshRasterizer): one fragment per output pixel
// averages its s x s block (colour) and picks the block's centre sample (geometry, coverage).

#if defined VERTEX_SHADER

in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.0, 1.0); }

#elif defined FRAGMENT_SHADER

uniform sampler2D color_samples;  // premultiplied rgba, background 0
uniform sampler2D geom_samples;   // normal xyz, z-distance
uniform int s;
layout(location = 0) out vec4 out_color;  // rgb composited on white, coverage at the centre
layout(location = 1) out vec4 out_geom;
void main() {
    ivec2 base = ivec2(gl_FragCoord.xy) * s;
    vec4 sum = vec4(0.0);
    for (int j = 0; j < s; ++j)
        for (int i = 0; i < s; ++i) sum += texelFetch(color_samples, base + ivec2(i, j), 0);
    vec4 avg = sum / float(s * s);
    ivec2 centre = base + ivec2(s / 2);
    out_color = vec4(avg.rgb + (1.0 - avg.a), texelFetch(color_samples, centre, 0).a);
    out_geom = texelFetch(geom_samples, centre, 0);
}

#endif
