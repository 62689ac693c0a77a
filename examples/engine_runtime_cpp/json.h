// A small JSON reader for the sidecar and the test vectors (RFC 8259): a clean machine has no
// JSON library, and the runtime must read only policy.json, policy.onnx and vectors.json.
//
// Numbers are doubles (the sidecar's float32 values are decimals that round back exactly when
// cast to float); strings are UTF-8 with every escape, \uXXXX surrogate pairs included; a
// repeated key keeps its last value, as Python's json does. Malformed input throws
// json::Error with the file's line and column, never crashes: nesting is bounded so a hostile
// file cannot exhaust the stack.
#pragma once

#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace json {

struct Error : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct Value {
  enum Type { Null, Bool, Number, String, Array, Object };
  Type type = Null;
  bool boolean = false;
  double number = 0.0;
  std::string string;
  std::vector<Value> array;
  std::vector<std::pair<std::string, Value>> object;  // in file order

  // The member `key`, or nullptr (also when this is not an object).
  const Value* find(const std::string& key) const {
    if (type != Object) return nullptr;
    for (const auto& kv : object)
      if (kv.first == key) return &kv.second;
    return nullptr;
  }
};

inline const char* type_name(Value::Type t) {
  switch (t) {
    case Value::Null: return "null";
    case Value::Bool: return "a boolean";
    case Value::Number: return "a number";
    case Value::String: return "a string";
    case Value::Array: return "an array";
    case Value::Object: return "an object";
  }
  return "?";
}

class Parser {
 public:
  Parser(const std::string& text, std::string source) : s_(text), source_(std::move(source)) {}

  Value parse() {
    skip_space();
    Value v = value(0);
    skip_space();
    if (i_ != s_.size()) fail("unexpected text after the JSON value");
    return v;
  }

 private:
  static constexpr int kMaxDepth = 256;  // the sidecar nests about 6 deep
  const std::string& s_;
  std::string source_;
  size_t i_ = 0;

  [[noreturn]] void fail(const std::string& what) const {
    size_t line = 1, col = 1;
    for (size_t k = 0; k < i_ && k < s_.size(); ++k) {
      if (s_[k] == '\n') ++line, col = 1;
      else ++col;
    }
    throw Error(source_ + ": malformed JSON at line " + std::to_string(line) + ", column " + std::to_string(col) + ": " + what);
  }

  bool at_end() const { return i_ >= s_.size(); }
  char peek() const { return at_end() ? '\0' : s_[i_]; }

  void skip_space() {
    while (!at_end() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }

  void expect_word(const char* word) {
    for (const char* w = word; *w; ++w, ++i_)
      if (at_end() || s_[i_] != *w) fail(std::string("expected '") + word + "'");
  }

  Value value(int depth) {
    if (depth > kMaxDepth) fail("nested deeper than " + std::to_string(kMaxDepth) + " levels");
    Value v;
    switch (peek()) {
      case '{': object(v, depth); break;
      case '[': array(v, depth); break;
      case '"': v.type = Value::String; v.string = string(); break;
      case 't': expect_word("true"); v.type = Value::Bool; v.boolean = true; break;
      case 'f': expect_word("false"); v.type = Value::Bool; v.boolean = false; break;
      case 'n': expect_word("null"); break;
      case '\0':
        if (at_end()) fail("unexpected end of the file");
        fail("unexpected character");
      default:
        if (peek() == '-' || (peek() >= '0' && peek() <= '9')) {
          v.type = Value::Number;
          v.number = number();
        } else {
          fail(std::string("unexpected character '") + peek() + "'");
        }
    }
    return v;
  }

  void object(Value& v, int depth) {
    v.type = Value::Object;
    ++i_;  // {
    skip_space();
    if (peek() == '}') { ++i_; return; }
    for (;;) {
      skip_space();
      if (peek() != '"') fail("expected a string key");
      std::string key = string();
      skip_space();
      if (peek() != ':') fail("expected ':' after a key");
      ++i_;
      skip_space();
      Value item = value(depth + 1);
      bool replaced = false;
      for (auto& kv : v.object)
        if (kv.first == key) { kv.second = std::move(item); replaced = true; break; }
      if (!replaced) v.object.emplace_back(std::move(key), std::move(item));
      skip_space();
      if (peek() == ',') { ++i_; continue; }
      if (peek() == '}') { ++i_; return; }
      fail("expected ',' or '}' in an object");
    }
  }

  void array(Value& v, int depth) {
    v.type = Value::Array;
    ++i_;  // [
    skip_space();
    if (peek() == ']') { ++i_; return; }
    for (;;) {
      skip_space();
      v.array.push_back(value(depth + 1));
      skip_space();
      if (peek() == ',') { ++i_; continue; }
      if (peek() == ']') { ++i_; return; }
      fail("expected ',' or ']' in an array");
    }
  }

  // The JSON number grammar, checked here; strtod then converts the checked text, correctly
  // rounded (the C locale's '.', which a program has unless it calls setlocale).
  double number() {
    size_t start = i_;
    if (peek() == '-') ++i_;
    if (peek() == '0') {
      ++i_;
    } else if (peek() >= '1' && peek() <= '9') {
      while (peek() >= '0' && peek() <= '9') ++i_;
    } else {
      fail("a number needs digits");
    }
    if (peek() == '.') {
      ++i_;
      if (!(peek() >= '0' && peek() <= '9')) fail("a number needs digits after '.'");
      while (peek() >= '0' && peek() <= '9') ++i_;
    }
    if (peek() == 'e' || peek() == 'E') {
      ++i_;
      if (peek() == '+' || peek() == '-') ++i_;
      if (!(peek() >= '0' && peek() <= '9')) fail("a number needs digits in its exponent");
      while (peek() >= '0' && peek() <= '9') ++i_;
    }
    std::string text = s_.substr(start, i_ - start);
    errno = 0;
    double x = std::strtod(text.c_str(), nullptr);
    if (errno == ERANGE && (x > 1.0 || x < -1.0)) {  // underflow to 0 is fine, as in Python
      i_ = start;
      fail("number out of range: " + text);
    }
    return x;
  }

  unsigned hex4() {
    unsigned u = 0;
    for (int k = 0; k < 4; ++k, ++i_) {
      char c = peek();
      u <<= 4;
      if (c >= '0' && c <= '9') u |= unsigned(c - '0');
      else if (c >= 'a' && c <= 'f') u |= unsigned(c - 'a' + 10);
      else if (c >= 'A' && c <= 'F') u |= unsigned(c - 'A' + 10);
      else fail("expected 4 hex digits after \\u");
    }
    return u;
  }

  static void put_utf8(std::string& out, uint32_t cp) {
    if (cp < 0x80) {
      out += char(cp);
    } else if (cp < 0x800) {
      out += char(0xC0 | (cp >> 6));
      out += char(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += char(0xE0 | (cp >> 12));
      out += char(0x80 | ((cp >> 6) & 0x3F));
      out += char(0x80 | (cp & 0x3F));
    } else {
      out += char(0xF0 | (cp >> 18));
      out += char(0x80 | ((cp >> 12) & 0x3F));
      out += char(0x80 | ((cp >> 6) & 0x3F));
      out += char(0x80 | (cp & 0x3F));
    }
  }

  std::string string() {
    ++i_;  // "
    std::string out;
    for (;;) {
      if (at_end()) fail("a string is not closed");
      unsigned char c = static_cast<unsigned char>(s_[i_]);
      if (c == '"') { ++i_; return out; }
      if (c < 0x20) fail("a control character in a string (write it as an escape)");
      if (c != '\\') { out += char(c); ++i_; continue; }
      ++i_;
      char e = peek();
      ++i_;
      switch (e) {
        case '"': out += '"'; break;
        case '\\': out += '\\'; break;
        case '/': out += '/'; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': {
          uint32_t cp = hex4();
          if (cp >= 0xD800 && cp <= 0xDBFF) {  // a high surrogate: its low half must follow
            if (peek() != '\\' || i_ + 1 >= s_.size() || s_[i_ + 1] != 'u') fail("a lone UTF-16 high surrogate");
            i_ += 2;
            uint32_t lo = hex4();
            if (lo < 0xDC00 || lo > 0xDFFF) fail("a UTF-16 high surrogate without its low surrogate");
            cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
          } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
            fail("a lone UTF-16 low surrogate");
          }
          put_utf8(out, cp);
          break;
        }
        default:
          --i_;
          fail("an unknown escape in a string");
      }
    }
  }
};

// Parse `text` (from `source`, for the error line).
inline Value parse(const std::string& text, const std::string& source) { return Parser(text, source).parse(); }

}  // namespace json
