#include "problems/srdf.hpp"

#include <tinyxml.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {

const SrdfGroup* Srdf::find_group(const std::string& name) const {
  for (const SrdfGroup& g : groups)
    if (g.name == name) return &g;
  return nullptr;
}

namespace {

std::string required(const TiXmlElement* e, const char* attribute, const std::string& source) {
  const char* v = e->Attribute(attribute);
  if (!v || !*v)
    throw Error(source + ":" + std::to_string(e->Row()) + ": <" + e->ValueStr() +
                "> needs attribute '" + attribute + "'");
  return v;
}

}  // namespace

Srdf load_srdf_string(const std::string& xml, const std::string& source) {
  TiXmlDocument doc;
  doc.Parse(xml.c_str());
  if (doc.Error())
    throw Error(source + ":" + std::to_string(doc.ErrorRow()) + ":" +
                std::to_string(doc.ErrorCol()) + ": malformed XML: " + doc.ErrorDesc());
  const TiXmlElement* robot = doc.FirstChildElement("robot");
  if (!robot) throw Error(source + ": not an SRDF (no <robot> element)");
  Srdf srdf;
  if (const char* name = robot->Attribute("name")) srdf.robot_name = name;
  for (const TiXmlElement* e = robot->FirstChildElement(); e; e = e->NextSiblingElement()) {
    const std::string tag = e->ValueStr();
    if (tag == "group") {
      SrdfGroup group;
      group.name = required(e, "name", source);
      for (const TiXmlElement* c = e->FirstChildElement(); c; c = c->NextSiblingElement()) {
        const std::string ctag = c->ValueStr();
        if (ctag == "chain")
          group.chains.emplace_back(required(c, "base_link", source),
                                    required(c, "tip_link", source));
        else if (ctag == "joint")
          group.joints.push_back(required(c, "name", source));
        else if (ctag == "link")
          group.links.push_back(required(c, "name", source));
        else if (ctag == "group")
          group.subgroups.push_back(required(c, "name", source));
      }
      srdf.groups.push_back(group);
    } else if (tag == "group_state") {
      SrdfGroupState state;
      state.name = required(e, "name", source);
      state.group = required(e, "group", source);
      for (const TiXmlElement* c = e->FirstChildElement("joint"); c;
           c = c->NextSiblingElement("joint")) {
        const std::string value = required(c, "value", source);
        char* end = nullptr;
        const double v = std::strtod(value.c_str(), &end);
        if (end == value.c_str() || *end != '\0' || !std::isfinite(v))
          throw Error(source + ":" + std::to_string(c->Row()) + ": bad joint value '" + value +
                      "'");
        state.joint_values[required(c, "name", source)] = v;
      }
      srdf.group_states.push_back(state);
    } else if (tag == "disable_collisions") {
      SrdfDisabledPair pair;
      pair.link1 = required(e, "link1", source);
      pair.link2 = required(e, "link2", source);
      if (const char* reason = e->Attribute("reason")) pair.reason = reason;
      srdf.disabled_collisions.push_back(pair);
    }
  }
  return srdf;
}

Srdf load_srdf_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open SRDF file");
  std::ostringstream text;
  text << in.rdbuf();
  return load_srdf_string(text.str(), path);
}

}  // namespace trajcal
