-- The POST /cmm/estimate body of the load scripts (benches/load_estimate.lua,
-- deploy/local-cluster.lua): N = 16 vehicles on the normals of a regular 16-gon, fixes
-- inside their lanes. Load it with dofile("benches/estimate_body.lua") from the repository
-- root.
local vehicles = {}
for i = 0, 15 do
  local angle = 2 * math.pi * i / 16
  local nx, ny = math.cos(angle), math.sin(angle)
  local offset = 0.4 * math.sin(3 * i)
  vehicles[#vehicles + 1] = string.format(
    '{"id":"v%d","fix":[%.6f,%.6f],"lane_point":[0,0],"normal":[%.6f,%.6f],"half_width":1.75,"sigma":0.5}',
    i, offset * nx + 0.3, offset * ny - 0.2, nx, ny)
end
return '{"vehicles":[' .. table.concat(vehicles, ",") .. ']}'
