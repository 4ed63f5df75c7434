#version 330 core
// Forward morphing (IMAvatar Eq. 5) of every mesh vertex, one fragment per vertex:
//   x_d = sum_j W_j T_j (x_c + sum_k psi_k E_k + sum_k f_k P_k)
// The output texel (i % W, i / W) holds vertex i. Run as a fragment pass because the
// fragment stage is where software GL (llvmpipe) is fast at texture fetches; on a GPU
// the cost is the same either way. Zero coefficients are skipped: adding 0 * E leaves
// the sum bit-identical, so the result depends on the state only, never on the history.

#if defined VERTEX_SHADER

void main() {
    // one triangle covering the viewport
    vec2 corner = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(corner, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER

uniform sampler2D canonical_tex;     // x_c
uniform sampler2DArray expr_tex;     // layer k: E_k, 50 layers
uniform sampler2DArray posedir_tex;  // layer k: P_k, 36 layers
uniform sampler2D weights_tex;       // W_0..W_3
uniform sampler2D weight4_tex;       // W_4
uniform int n_expr;                  // active (non-zero) expression coefficients
uniform int expr_index[50];
uniform float expr_value[50];
uniform int n_posef;                 // active (non-zero) pose features
uniform int posef_index[36];
uniform float posef_value[36];
uniform mat4 bones[5];               // canonical -> deformed bone transforms T_j

out vec4 skinned;

void main() {
    ivec2 texel = ivec2(gl_FragCoord.xy);
    vec3 offset = vec3(0.0);
    for (int i = 0; i < n_expr; ++i)
        offset += expr_value[i] * texelFetch(expr_tex, ivec3(texel, expr_index[i]), 0).xyz;
    for (int i = 0; i < n_posef; ++i)
        offset += posef_value[i] * texelFetch(posedir_tex, ivec3(texel, posef_index[i]), 0).xyz;
    vec3 x = texelFetch(canonical_tex, texel, 0).xyz + offset;
    vec4 w = texelFetch(weights_tex, texel, 0);
    float w4 = texelFetch(weight4_tex, texel, 0).x;
    mat4 T = w.x * bones[0] + w.y * bones[1] + w.z * bones[2] + w.w * bones[3] + w4 * bones[4];
    skinned = vec4((T * vec4(x, 1.0)).xyz, 1.0);
}

#endif
