#version 330 core
// Area-weighted vertex normals of the skinned mesh, one fragment per vertex: the sum of
// cross(p_a - p_v, p_b - p_v) over the faces around v, in a fixed order.

#if defined VERTEX_SHADER

void main() {
    vec2 corner = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(corner, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER

// WIDTH_LOG2 (defined by the loader): all three textures are 2^WIDTH_LOG2 texels wide, so
// item i sits at (i & mask, i >> WIDTH_LOG2): shifts, not integer divisions (slow in software GL)
uniform sampler2D skinned_tex;   // skinned positions, vertex i at texel(i)
uniform isampler2D ranges_tex;   // (start, count) into the corner pairs
uniform isampler2D pairs_tex;    // (a, b): the other two corners of one face around v

out vec4 normal;

ivec2 texel_of(int i) { return ivec2(i & ((1 << WIDTH_LOG2) - 1), i >> WIDTH_LOG2); }
vec3 position(int i) { return texelFetch(skinned_tex, texel_of(i), 0).xyz; }

void main() {
    ivec2 texel = ivec2(gl_FragCoord.xy);
    ivec2 range = texelFetch(ranges_tex, texel, 0).xy;
    vec3 p = texelFetch(skinned_tex, texel, 0).xyz;
    vec3 n = vec3(0.0);
    for (int k = range.x; k < range.x + range.y; ++k) {
        ivec2 ab = texelFetch(pairs_tex, texel_of(k), 0).xy;
        n += cross(position(ab.x) - p, position(ab.y) - p);
    }
    float len = length(n);
    normal = vec4(len > 0.0 ? n / len : vec3(0.0), 0.0);
}

#endif
