#pragma once
// URDF -> Model through urdfdom. Malformed XML is reported with file:line (TinyXML), URDF
// semantic errors with urdfdom's own message; both as one trajcal::Error. Keeps limits,
// inertials and collision geometry (sphere, box, cylinder, capsule, mesh) for later stages.
#include <string>

#include "problems/model.hpp"

namespace trajcal {

Model load_urdf_file(const std::string& path);
// `source` names the text in error messages (a file name, "<string>").
Model load_urdf_string(const std::string& xml, const std::string& source = "<string>");

}  // namespace trajcal
