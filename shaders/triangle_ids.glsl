#version 330
// Triangle ids of a mesh (render/triangle_ids.py GLRasterizer, the fast tracer's seeds): 1 + gl_PrimitiveID
// per pixel into an integer texture, 0 = background.

#if defined VERTEX_SHADER

uniform mat4 mvp;
in vec3 in_pos;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); }

#elif defined FRAGMENT_SHADER

out int tri_id;
void main() { tri_id = gl_PrimitiveID + 1; }  // 0 = background

#endif
