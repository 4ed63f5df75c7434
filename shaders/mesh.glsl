#version 330 core
// Draws the skinned mesh (positions and normals from the skinning passes, shaders/skin.glsl and
// shaders/normals.glsl, copied into vertex buffers). The loader defines (one program for each
// combination, so that software GL runs no branch it does not need):
//   MODE      0: lit colour, 1: camera-frame normal as (n + 1) / 2, 2: albedo, unlit
//   LIGHTING  0: fixed key + head + ambient lights in the camera frame (viewer/shading.py)
//             1: the avatar's learned irradiance, albedo * sum_k c_k Y_k(n) over the 9 real spherical
//                harmonics of the world-frame normal: the implicit render's formula
//                (imavatar/fields/shading.py); sh[k] holds c_k times Y_k's constant
//             2: none (the colours hold their shading)
//   TEXTURED  0: vertex colours and normals; 1: albedo and canonical-normal maps over the UV charts
// Normals are interpolated in the world frame where the SH light or a normal map needs them, else
// in the camera frame (what the fixed lights and the normals view use), turned once per vertex.
#define WORLD_NORMALS (LIGHTING == 1 || TEXTURED == 1)

#if defined VERTEX_SHADER

in vec3 in_position;
in vec3 in_normal;       // skinned vertex normal, world frame
in vec3 in_rest_normal;  // the same vertex's canonical normal
in vec2 in_uv;
in vec3 in_color;
uniform mat4 view;
uniform mat4 proj;
out vec3 v_normal;
out vec3 v_rest_normal;
out vec2 v_uv;
out vec3 v_color;

void main() {
#if WORLD_NORMALS
    v_normal = in_normal;
#else
    v_normal = mat3(view) * in_normal;
#endif
    v_rest_normal = in_rest_normal;
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = proj * view * vec4(in_position, 1.0);
}

#elif defined FRAGMENT_SHADER

in vec3 v_normal;
in vec3 v_rest_normal;
in vec2 v_uv;
in vec3 v_color;
uniform sampler2D albedo_map;
uniform sampler2D normal_map;  // canonical unit normals of the implicit surface as (n + 1) / 2
uniform vec3 sh[9];
uniform mat4 view;
uniform float ambient;
uniform float key;
uniform float head;
uniform vec3 key_dir;
uniform vec3 head_dir;
out vec4 frag;

vec3 unit(vec3 v) {
    float len = length(v);
    return len > 0.0 ? v / len : vec3(0.0);
}

// x turned by the smallest rotation that takes unit a onto unit b (Rodrigues with v = a x b, c = a . b)
vec3 turn(vec3 x, vec3 a, vec3 b) {
    vec3 v = cross(a, b);
    float c = dot(a, b);
    if (c <= -0.999) return x;  // opposite directions: no smallest rotation
    return x * c + cross(v, x) + v * (dot(v, x) / (1.0 + c));
}

// The shading normal, world frame. A normal map holds the implicit surface's canonical normal m: it
// turns with the smallest rotation that takes the canonical mesh normal onto the skinned one. That
// is the surface's own turn, bones and blendshapes alike, up to a twist about the normal, which
// moves m by about (twist angle) x sin(angle between m and the mesh normal): a product of two small
// angles, the map tilting the coarse normal by a few degrees.
vec3 surface_normal() {
    vec3 n = unit(v_normal);
#if TEXTURED
    n = unit(turn(texture(normal_map, v_uv).xyz * 2.0 - 1.0, unit(v_rest_normal), n));
#endif
    return n;
}

vec3 sh_irradiance(vec3 n) {  // the order of imavatar.fields.shading.sh_basis
    return sh[0] + sh[1] * n.y + sh[2] * n.z + sh[3] * n.x + sh[4] * (n.x * n.y) + sh[5] * (n.y * n.z)
         + sh[6] * (3.0 * n.z * n.z - 1.0) + sh[7] * (n.x * n.z) + sh[8] * (n.x * n.x - n.y * n.y);
}

void main() {
    vec3 n = surface_normal();
    if (!gl_FrontFacing) n = -n;
#if WORLD_NORMALS
    vec3 n_cam = mat3(view) * n;
#else
    vec3 n_cam = n;
#endif
#if MODE == 1
    frag = vec4(0.5 * (n_cam + 1.0), 1.0);
#else
#if TEXTURED
    vec3 colour = texture(albedo_map, v_uv).rgb;
#else
    vec3 colour = v_color;
#endif
#if MODE == 0 && LIGHTING == 1
    colour *= sh_irradiance(n);
#elif MODE == 0 && LIGHTING == 0
    colour *= ambient + key * max(dot(n_cam, key_dir), 0.0) + head * max(dot(n_cam, head_dir), 0.0);
#endif
    frag = vec4(clamp(colour, 0.0, 1.0), 1.0);
#endif
}

#endif
