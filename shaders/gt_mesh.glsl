#version 330
// The ground-truth renderer's mesh pass (data/gt_render.py MeshRasterizer): Lambertian shading of vertex colours
// under up to four directional lights into supersampled colour and geometry (normal, z-distance)
// targets. Vertices arrive in camera coordinates.

#if defined VERTEX_SHADER

uniform mat4 proj;
in vec3 in_pos;     // camera coordinates
in vec3 in_normal;  // camera frame
in vec3 in_color;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
void main() {
    v_pos = in_pos;
    v_normal = in_normal;
    v_color = in_color;
    gl_Position = proj * vec4(in_pos, 1.0);
}

#elif defined FRAGMENT_SHADER

const int MAX_LIGHTS = 4;
uniform vec3 light_dir[MAX_LIGHTS];   // unit, camera frame, towards the light
uniform float light_power[MAX_LIGHTS];
uniform float ambient;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_geom;  // normal xyz, z-distance
void main() {
    vec3 n = normalize(v_normal);
    // the side of the surface that faces the camera is the one we see
    if (!gl_FrontFacing) n = -n;
    float shade = ambient;
    for (int i = 0; i < MAX_LIGHTS; ++i) shade += light_power[i] * max(dot(n, light_dir[i]), 0.0);
    out_color = vec4(clamp(v_color * shade, 0.0, 1.0), 1.0);
    out_geom = vec4(n, -v_pos.z);
}

#endif
