#version 330 core
// Draws the skinned mesh: shaded vertex colours (mode 0) or camera-frame normals as
// (n + 1) / 2 (mode 1). Lighting constants come from viewer/shading.py.

#if defined VERTEX_SHADER

in vec3 in_position;
in vec3 in_normal;
in vec3 in_color;
uniform mat4 view;
uniform mat4 proj;
out vec3 v_normal;  // camera frame
out vec3 v_color;

void main() {
    vec4 p_cam = view * vec4(in_position, 1.0);
    v_normal = mat3(view) * in_normal;
    v_color = in_color;
    gl_Position = proj * p_cam;
}

#elif defined FRAGMENT_SHADER

in vec3 v_normal;
in vec3 v_color;
uniform int mode;
uniform float ambient;
uniform float key;
uniform float head;
uniform vec3 key_dir;
uniform vec3 head_dir;
out vec4 frag;

void main() {
    float len = length(v_normal);
    vec3 n = len > 0.0 ? v_normal / len : vec3(0.0);
    if (!gl_FrontFacing) n = -n;
    if (mode == 1) {
        frag = vec4(0.5 * (n + 1.0), 1.0);
    } else {
        float light = ambient + key * max(dot(n, key_dir), 0.0) + head * max(dot(n, head_dir), 0.0);
        frag = vec4(clamp(v_color * light, 0.0, 1.0), 1.0);
    }
}

#endif
